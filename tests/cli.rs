//! Runs the real binaries on small inputs (rav1e style).
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::formats::{read, Format};
use pct::{Budget, Limits};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const SAMPLE: &str = "testdata/ouster-os0-32.bin";

const BINARIES: [&str; 4] = ["pct-enc", "pct-dec", "pct-info", "pct-eval"];

fn bin(name: &str) -> Command {
    let path = match name {
        "pct-enc" => env!("CARGO_BIN_EXE_pct-enc"),
        "pct-dec" => env!("CARGO_BIN_EXE_pct-dec"),
        "pct-info" => env!("CARGO_BIN_EXE_pct-info"),
        "pct-eval" => env!("CARGO_BIN_EXE_pct-eval"),
        _ => unreachable!(),
    };
    let mut c = Command::new(path);
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("binary runs")
}

fn ok(cmd: &mut Command) -> Output {
    let out = run(cmd);
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn fails(cmd: &mut Command) -> String {
    let out = run(cmd);
    assert_eq!(out.status.code(), Some(1), "should fail with 1: {}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(err.lines().any(|l| l.starts_with("pct-") && l.contains(": error: ")), "error names the program: {err}");
    assert!(!err.contains("panicked") && !err.contains("RUST_BACKTRACE"), "no panic: {err}");
    err
}

/// Runs a command that must fail with exit status 2 (bad usage); returns its stderr.
fn misused(cmd: &mut Command) -> String {
    let out = run(cmd);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "should fail with 2 (usage): {err}");
    assert!(!err.contains("panicked") && !err.contains("RUST_BACKTRACE"), "no panic: {err}");
    err
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn points(path: &Path, format: Format) -> usize {
    let bytes = std::fs::read(path).unwrap();
    read(&bytes, format, &Budget::new(Limits::default())).unwrap().len()
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn sample_points() -> usize {
    std::fs::metadata(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)).unwrap().len() as usize / 16
}

#[test]
fn encode_info_decode_every_output_format() {
    let dir = tmp();
    let pct = dir.path().join("s.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct).arg("--chunks")).stdout).unwrap();
    assert!(info.contains(&format!("points:          {}", sample_points())), "{info}");
    assert!(info.contains("model hash:      none"), "{info}");
    assert!(info.contains("CHNK"), "{info}");
    for (ext, format) in
        [("ply", Format::Ply), ("bin", Format::Kitti), ("pcd", Format::Pcd), ("las", Format::Las), ("laz", Format::Laz)]
    {
        let out = dir.path().join(format!("s.{ext}"));
        ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out));
        assert_eq!(points(&out, format), sample_points(), "{ext}");
    }
    let ascii = dir.path().join("a.ply");
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&ascii).arg("--ascii"));
    assert!(std::fs::read(&ascii).unwrap().starts_with(b"ply\nformat ascii 1.0"));
}

#[test]
fn stdin_to_stdout_pipeline() {
    let input = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)).unwrap();
    let mut enc = bin("pct-enc")
        .args(["-", "-o", "-", "--format", "kitti"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = enc.stdin.take().unwrap();
    let writer = std::thread::spawn(move || std::io::Write::write_all(&mut stdin, &input));
    let out = enc.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(out.status.success());
    assert!(out.stdout.starts_with(b"\x89PCT\r\n\x1a\n"));
    let dir = tmp();
    let pct = dir.path().join("p.pct");
    std::fs::write(&pct, &out.stdout).unwrap();
    let ply = ok(bin("pct-dec").arg(&pct).args(["-o", "-"]));
    assert!(ply.stdout.starts_with(b"ply\n"));
    let cloud = read(&ply.stdout, Format::Ply, &Budget::new(Limits::default())).unwrap();
    assert_eq!(cloud.len(), sample_points());
}

#[test]
fn precision_bounds_the_error() {
    let dir = tmp();
    let orig = read(
        &std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)).unwrap(),
        Format::Kitti,
        &Budget::new(Limits::default()),
    )
    .unwrap();
    let decoded = |extra: &[&str], dec_extra: &[&str]| {
        let (pct, bin_out) = (dir.path().join("s.pct"), dir.path().join("s.bin"));
        ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).args(["--precision", "0.05", "--force"]).args(extra));
        let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
        ok(bin("pct-dec").arg(&pct).arg("-o").arg(&bin_out).arg("--force").args(dec_extra));
        let back = read(&std::fs::read(&bin_out).unwrap(), Format::Kitti, &Budget::new(Limits::default())).unwrap();
        (pct::metrics::distortion(&orig.positions, &back.positions), info)
    };
    // Without refinement every point is its cell's centre: half a step per axis is at most
    // 0.025 * sqrt(3) m away; allow the f32 rounding of .bin.
    // (On the grid: in scan order, spec §8.10, a file without refinement has no cells.)
    let (plain, info) = decoded(&["--no-refine", "--no-scan"], &[]);
    assert!(plain.hausdorff <= 0.025 * 3f64.sqrt() + 1e-4, "hausdorff {}", plain.hausdorff);
    assert!(info.contains("refinement:      none"), "{info}");
    // Refinement (spec §10.1) moves a point by up to half a cell more, and brings the cloud closer.
    let (refined, info) = decoded(&["--no-scan"], &[]);
    // Filter 3: up to half a cell of offset and 0.3 x sqrt 2 of spread per axis from the centre.
    let reach = 0.025 + 0.05 * (0.5 + 0.3 * 2f64.sqrt());
    assert!(refined.hausdorff <= reach * 3f64.sqrt() + 1e-4, "hausdorff {}", refined.hausdorff);
    assert!(info.contains("refinement:      filter 3"), "{info}");
    assert!(refined.d1_mse() < plain.d1_mse() * 0.95, "refined {refined:?}, plain {plain:?}");
    // pct-dec --no-refine reads the same file as a 1.1 decoder would: the cells' centres.
    let (centres, _) = decoded(&["--no-scan"], &["--no-refine"]);
    assert_eq!(centres, plain);
    // By default this sweep is coded in scan order (spec §8.10): each point within half a step
    // along its ray and half a step of arc across it, for fewer bits than the refined grid file
    // (measured: 13 % fewer, D1 error 13 % higher).
    let bytes = |info: &str| -> u64 {
        let line = info.lines().find(|l| l.starts_with("size:")).unwrap();
        line.split_whitespace().nth(1).unwrap().parse().unwrap()
    };
    let (_, grid_info) = decoded(&["--no-scan"], &[]);
    let (scan, info) = decoded(&[], &[]);
    assert!(info.contains("partition:       scan order"), "{info}");
    assert!(scan.hausdorff <= 0.025 * 3f64.sqrt() + 1e-4, "hausdorff {}", scan.hausdorff);
    assert!(bytes(&info) < bytes(&grid_info), "{info}\n{grid_info}");
    assert!(scan.d1_mse() < 1.2 * refined.d1_mse(), "scan {scan:?}, refined {refined:?}");
}

#[test]
fn errors_name_the_problem_and_leave_no_output() {
    let dir = tmp();
    let out = dir.path().join("o.pct");
    let err = fails(bin("pct-enc").arg("no/such/file.bin").arg("-o").arg(&out));
    assert!(err.contains("no/such/file.bin"), "{err}");
    assert!(!out.exists());

    let odd = dir.path().join("odd.bin");
    std::fs::write(&odd, [0u8; 20]).unwrap();
    let err = fails(bin("pct-enc").arg(&odd).arg("-o").arg(&out));
    assert!(err.contains("20") && err.contains("multiple of 16"), "{err}");
    assert!(!out.exists());

    // A truncated .pct: error naming the truncation, no PLY written.
    let pct = dir.path().join("s.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    let bytes = std::fs::read(&pct).unwrap();
    let cut = dir.path().join("cut.pct");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let ply = dir.path().join("cut.ply");
    let err = fails(bin("pct-dec").arg(&cut).arg("-o").arg(&ply));
    assert!(err.contains("truncated"), "{err}");
    assert!(!ply.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3, "no temporary files left");

    let err = fails(bin("pct-dec").arg(SAMPLE).arg("-o").arg(&ply));
    assert!(err.contains("not a .pct file"), "{err}");
}

#[test]
fn overwrite_rules() {
    let dir = tmp();
    let pct = dir.path().join("s.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    let err = fails(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    assert!(err.contains("--force"), "{err}");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).arg("--force"));
    let copy: PathBuf = dir.path().join("in.bin");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE), &copy).unwrap();
    let err = fails(bin("pct-enc").arg(&copy).arg("-o").arg(&copy).arg("--force"));
    assert!(err.contains("refusing to overwrite the input"), "{err}");
    assert_eq!(std::fs::metadata(&copy).unwrap().len() as usize, sample_points() * 16);
}

#[test]
fn non_finite_points_dropped_or_rejected() {
    let dir = tmp();
    let input = dir.path().join("nan.bin");
    let mut bytes = Vec::new();
    for p in [[1.0f32, 2.0, 3.0, 0.5], [f32::NAN, 0.0, 0.0, 0.1], [4.0, f32::INFINITY, 1.0, 0.2], [0.5, 0.5, 0.5, 0.3]]
    {
        for c in p {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    std::fs::write(&input, &bytes).unwrap();
    let out = dir.path().join("nan.pct");
    let run_ok = ok(bin("pct-enc").arg(&input).arg("-o").arg(&out));
    let stderr = String::from_utf8_lossy(&run_ok.stderr);
    assert!(stderr.contains("dropped 2 points with non-finite coordinates"), "{stderr}");
    let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
    assert!(info.contains("points:          2"), "{info}");
    let strict = dir.path().join("strict.pct");
    let err = fails(bin("pct-enc").arg(&input).arg("-o").arg(&strict).arg("--strict"));
    assert!(err.contains("2 points have non-finite coordinates"), "{err}");
    assert!(!strict.exists());
}

#[test]
fn max_version_writes_files_older_readers_read() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/ouster-os0-32.bin");
    let dir = tmp();
    let format = |extra: &[&str]| -> (String, usize) {
        let out = dir.path().join("v.pct");
        ok(bin("pct-enc")
            .arg(&sample)
            .arg("-o")
            .arg(&out)
            .args(["--precision", "0.2", "--merge-duplicates", "-f"])
            .args(extra));
        let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
        let line = info.lines().find(|l| l.starts_with("format:")).unwrap().to_string();
        ok(bin("pct-dec").arg(&out).arg("-o").arg(dir.path().join("v.ply")).arg("-f"));
        (line, std::fs::metadata(&out).unwrap().len() as usize)
    };
    // The newest names the direct mode's trained contexts (spec §8.3.8, 1.17); without them the
    // file is what 1.4 wrote.
    let (newest, _) = format(&[]);
    assert!(newest.ends_with(".pct 1.17"), "{newest}");
    let (v14, size) = format(&["--max-version", "1.16"]);
    assert!(v14.ends_with(".pct 1.4"), "{v14}");
    // 1.3: the density table stays, the intensities are coded as 1.3 did (larger).
    let (v13, size13) = format(&["--max-version", "1.3"]);
    assert!(v13.ends_with(".pct 1.3") && size13 > size, "{v13}: {size13} vs {size} bytes");
    assert!(format(&["--max-version", "1.2"]).0.ends_with(".pct 1.2"));
    assert!(format(&["--max-version", "1.1"]).0.ends_with(".pct 1.1"));
    let err =
        misused(bin("pct-enc").arg(&sample).arg("-o").arg(dir.path().join("x.pct")).args(["--max-version", "2.0"]));
    assert!(err.contains("--max-version 2.0"), "{err}");
}

#[test]
fn classes_returns_and_colours_are_kept_unless_an_older_file_is_asked_for() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    let dir = tmp();
    let encode = |extra: &[&str]| -> (String, String, u64) {
        let out = dir.path().join("c.pct");
        let enc = ok(bin("pct-enc").arg(&fixture).arg("-o").arg(&out).arg("-f").args(extra));
        let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
        (String::from_utf8_lossy(&enc.stderr).into_owned(), info, std::fs::metadata(&out).unwrap().len())
    };
    let (_, info, size) = encode(&[]);
    assert!(
        info.contains(".pct 1.16") && info.contains("classification:  yes") && info.contains("returns:         yes"),
        "{info}"
    );
    // The fixture's colours: 8-bit values in LAS's 16-bit fields.
    assert!(info.contains("colour:          yes, 16 bits a channel"), "{info}");
    assert!(info.contains("  red                                     39..=249\n"), "{info}");
    // pct-info counts the decoded classes, with their ASPRS names.
    assert!(info.contains("class   1 unclassified") && info.contains("789\n"), "{info}");
    assert!(info.contains("class   2 ground") && info.contains("276\n"), "{info}");
    // And the returns: the fixture's 789 single returns, 105 first of two.
    assert!(info.contains("  return  1 of  1") && info.contains(" 789\n"), "{info}");
    assert!(info.contains("  return  1 of  2                          105\n"), "{info}");
    assert!(info.contains("class flags:     yes") && info.contains("  withheld"), "{info}");
    // An older version drops the LAS point fields too (they came with 1.8); the --no-* options
    // drop only what they name.
    for (extra, version, lost) in [
        (&["--max-version", "1.4"][..], "1.4", "(classification, returns, classification flags, colour, GPS time"),
        (
            &["--no-classification", "--no-returns", "--no-flags", "--no-colour"],
            "1.16",
            "the points' classification, returns, classification flags, colour are not",
        ),
    ] {
        let (said, info, smaller) = encode(extra);
        assert!(info.contains(&format!(".pct {version}")) && info.contains("classification:  no"), "{extra:?}: {info}");
        assert!(info.contains("returns:         no") && info.contains("class flags:     no"), "{extra:?}: {info}");
        assert!(info.contains("colour:          no"), "{extra:?}: {info}");
        assert!(smaller < size, "{extra:?}: {smaller} vs {size} bytes");
        assert!(said.contains(lost), "{extra:?}: {said}");
    }
    for (extra, version, lost) in [
        (&["--no-classification"][..], "1.16", "the points' classification are not (--no-classification)"),
        (&["--no-returns"], "1.16", "the points' returns are not (--no-returns)"),
        (&["--no-flags"], "1.16", "the points' classification flags are not (--no-flags)"),
        (&["--no-colour"], "1.16", "the points' colour are not (--no-colour)"),
        // Before the records layout (1.14) the grid, each chunk in its acquisition order (1.11).
        (&["--max-version", "1.11"], "1.11", "the LAS header and its VLRs are kept"),
        // Before the acquisition order (1.11) the LAS fields in chunk order, as 1.8 coded them.
        (&["--max-version", "1.10"], "1.8", "the LAS header and its VLRs are kept"),
        (&["--max-version", "1.5"], "1.5", "(colour, GPS time"),
    ] {
        let (said, info, _) = encode(extra);
        assert!(info.contains(&format!(".pct {version}")), "{extra:?}: {info}");
        assert!(said.contains(lost), "{extra:?}: {said}");
    }
    // A decoded file that has classes, written where they have no field: said, not silent.
    ok(bin("pct-enc").arg(&fixture).arg("-o").arg(dir.path().join("c.pct")).arg("-f"));
    for (ext, noted) in [("bin", true), ("pcd", true), ("ply", false), ("laz", false)] {
        let dec = ok(bin("pct-dec").arg(dir.path().join("c.pct")).arg("-o").arg(dir.path().join(format!("c.{ext}"))));
        let said = String::from_utf8_lossy(&dec.stderr);
        assert_eq!(said.contains("classes and returns are not written"), noted, "{ext}: {said}");
        assert_eq!(said.contains("colours are not written"), ext == "bin", "{ext}: {said}");
        // The fixture's colours never exceed 255: PCD gets them as they are, nothing lost.
        assert!(!said.contains("high bytes"), "{ext}: {said}");
    }
    let ply = read(&std::fs::read(dir.path().join("c.ply")).unwrap(), Format::Ply, &Budget::new(Limits::default()));
    let classes = ply.unwrap().classification.unwrap();
    assert_eq!((classes.iter().filter(|&&c| c == 1).count(), classes.iter().filter(|&&c| c == 2).count()), (789, 276));
}

#[test]
fn help_lists_examples_and_nan_policy() {
    let help = String::from_utf8(ok(bin("pct-enc").arg("--help")).stdout).unwrap();
    assert!(help.contains("Examples:") && help.contains("--strict") && help.contains("non-finite"), "{help}");
    let help = String::from_utf8(ok(bin("pct-dec").arg("--help")).stdout).unwrap();
    assert!(help.contains("Examples:") && help.contains("--ascii"), "{help}");
}

/// A LAS point's grid cell, intensity bits, class, returns and colour.
type LasPoint = ([i64; 3], u32, u8, [u8; 2], [u16; 3]);

#[test]
fn las_tile_keeps_header_crs_and_exact_points_at_its_own_scale_by_default() {
    // The fixture has no CRS: give it a GeoTIFF key directory and a WKT record, as map tiles have.
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    let mut orig = read(&std::fs::read(&fixture).unwrap(), Format::Las, &Budget::new(Limits::default())).unwrap();
    let vlr = |record_id: u16, description: &str, data: &[u8]| pct::LasVlr {
        user_id: "LASF_Projection".into(),
        record_id,
        description: description.into(),
        data: data.to_vec(),
    };
    let las = orig.las.as_mut().unwrap();
    las.vlrs.push(vlr(34735, "GeoKeyDirectoryTag", &[1, 0, 1, 0, 0, 0, 1, 0, 0x0c, 0x0c, 0, 0, 1, 0, 0x7f, 0x7f]));
    las.vlrs.push(vlr(2112, "OGC WKT", b"PROJCS[\"ETRS89 / UTM zone 32N\"]\0"));
    let meta = orig.las.clone().unwrap();
    let dir = tmp();
    let src = dir.path().join("crs.las");
    pct::formats::write(&orig, Format::Las, Default::default(), std::fs::File::create(&src).unwrap()).unwrap();
    let pct = dir.path().join("t.pct");
    // No --precision: the tile's own scale, said; a precision given is used as it is.
    let coarse = ok(bin("pct-enc").arg(&src).arg("-o").arg(&pct).args(["--precision", "0.05"]));
    assert!(!stderr(&coarse).contains("own scale"), "{}", stderr(&coarse));
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    assert!(info.contains("precision:       0.05 m"), "{info}");
    let enc = ok(bin("pct-enc").arg(&src).arg("-o").arg(&pct).arg("-f"));
    // The user learns what an archive of this tile would lose.
    let said = String::from_utf8_lossy(&enc.stderr);
    let scale = format!("coded at the tile's own scale, {} m, without loss", meta.scale[0]);
    assert!(said.contains(&scale), "{said}");
    assert!(
        said.contains(
            "intensity, classification, returns, classification flags, colour, every other field of each LAS \
             point record (GPS time"
        ),
        "{said}"
    );
    assert!(said.contains("the LAS header and its VLRs are kept") && !said.contains("are not"), "{said}");
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    assert!(info.contains("LAS source:      LAS 1.2, point format 3"), "{info}");
    assert!(info.contains("2112") && info.contains("34735"), "{info}");
    for ext in ["las", "laz"] {
        let out = dir.path().join(format!("t.{ext}"));
        ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out));
        let back = read(&std::fs::read(&out).unwrap(), Format::Las, &Budget::new(Limits::default())).unwrap();
        let m = back.las.clone().unwrap();
        assert_eq!(
            (m.version, m.point_format, m.scale, m.offset),
            (meta.version, meta.point_format, meta.scale, meta.offset)
        );
        let crs = |v: &pct::LasMetadata| -> Vec<(u16, Vec<u8>)> {
            v.vlrs.iter().filter(|r| r.user_id == "LASF_Projection").map(|r| (r.record_id, r.data.clone())).collect()
        };
        assert_eq!(crs(&m).len(), 2);
        assert_eq!(crs(&m), crs(&meta), "CRS records survive");
        // At the LAS file's own scale the grid is the LAS grid: the points come back exactly,
        // each with its intensity, class, returns and colour.
        let points = |c: &pct::PointCloud| {
            let (int, class) = (c.intensity.as_ref().unwrap(), c.classification.as_ref().unwrap());
            let (returns, colour) = (c.returns.as_ref().unwrap(), c.colour.as_ref().unwrap());
            let mut v: Vec<LasPoint> = (0..c.len())
                .map(|i| {
                    let q = c.positions[i].map(|x| (x / meta.scale[0]).round() as i64);
                    (q, int[i].to_bits(), class[i], returns[i], colour[i])
                })
                .collect();
            v.sort();
            v
        };
        assert_eq!(points(&orig), points(&back), "{ext}");
    }
}

#[test]
fn learned_mode_from_the_command_line() {
    let dir = tmp();
    let pct = dir.path().join("l.pct");
    // Without refinement, where the mode decision picks learned voxels (with filter 3 it picks
    // hardly any: direct coding is ahead, doc/learned.md).
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).args(["--code-len", "18", "--precision", "0.3", "--no-refine"]));
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    let hash = pct::learned::embedded_for_code_len(18).unwrap().sha256_hex;
    assert!(info.contains(&format!("model hash:      {hash}")), "{info}");
    assert!(info.contains("learned:"), "{info}");
    let ply = dir.path().join("l.ply");
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&ply));
    assert_eq!(points(&ply, Format::Ply), sample_points());
    let err = misused(bin("pct-enc").arg(SAMPLE).arg("-o").arg(dir.path().join("x.pct")).args(["--code-len", "5"]));
    assert!(err.contains("no embedded model") && err.contains("18"), "{err}");
}

#[test]
fn the_readmes_main_job_is_the_default_use_and_works() {
    // The README's first command: encode the shipped sample with the defaults, decode it, show it.
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let line = readme.lines().find(|l| l.starts_with("cargo run --release --bin pct-enc")).unwrap();
    let steps: Vec<&str> = line.split(" && ").collect();
    let names: Vec<&str> = steps.iter().map(|s| s.split_whitespace().nth(4).unwrap()).collect();
    assert_eq!(names, ["pct-enc", "pct-dec", "pct-info"], "{line}");
    let dir = tmp();
    let local = |a: &str| match a {
        "sample.pct" | "sample.ply" => dir.path().join(a).display().to_string(),
        _ => a.to_string(),
    };
    let mut outputs = Vec::new();
    for (step, name) in steps.iter().zip(&names) {
        let args: Vec<String> = step.split_whitespace().skip_while(|&w| w != "--").skip(1).map(local).collect();
        // The typical use: no precision, mode or model options.
        assert!(args.iter().all(|a| !a.starts_with("--") || a == "--force"), "{step}");
        outputs.push(String::from_utf8(ok(bin(name).args(&args)).stdout).unwrap());
    }
    assert_eq!(points(&dir.path().join("sample.ply"), Format::Ply), sample_points());
    assert!(outputs[2].contains("points:") && outputs[2].contains("precision"), "{}", outputs[2]);
}

#[test]
fn coarse_precisions_use_the_learned_transform_only_without_refinement() {
    let dir = tmp();
    let info = |args: &[&str]| {
        let pct = dir.path().join("c.pct");
        ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).arg("--force").args(args));
        String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap()
    };
    let l9 = pct::learned::embedded_for_code_len(9).unwrap().sha256_hex;
    // By default a coarse step is coded directly and refined with filter 3, which beats the models.
    let default = info(&["--precision", "0.2"]);
    assert!(default.contains("model hash:      none") && default.contains("refinement:      filter 3"), "{default}");
    assert!(default.contains("voxel size:      8 x 8 x 40 m"), "{default}");
    // Without refinement the l = 9 model is offered voxels, as it wins there.
    let coarse = info(&["--precision", "0.2", "--no-refine"]);
    assert!(coarse.contains(&format!("model hash:      {l9}")), "{coarse}");
    assert!(coarse.contains("learned quant:") && !coarse.contains("learned: 0)"), "{coarse}");
    let direct = info(&["--precision", "0.2", "--direct", "--no-refine"]);
    assert!(direct.contains("model hash:      none") && direct.contains("learned: 0)"), "{direct}");
    // --no-learned: neither the models nor a refinement filter (all fitted on training data).
    let untrained = info(&["--precision", "0.2", "--no-learned"]);
    assert!(untrained.contains("model hash:      none") && untrained.contains("refinement:      none"), "{untrained}");
    let fine = info(&[]);
    assert!(fine.contains("model hash:      none") && fine.contains("partition:       scan order"), "1 cm: {fine}");
    // Voxels: the models' 1 x 1 x 10 m when they are offered voxels, larger ones for direct alone.
    assert!(coarse.contains("voxel size:      1 x 1 x 10 m"), "{coarse}");
    assert!(fine.contains("voxel size:      8 x 8 x 40 m") && direct.contains("8 x 8 x 40 m"), "{fine}");
    assert!(info(&["--voxel-size", "2"]).contains("voxel size:      2 x 2 x 2 m"));
    let out =
        run(bin("pct-enc").arg(SAMPLE).arg("-o").arg(dir.path().join("x.pct")).args(["--direct", "--code-len", "9"]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--direct") && err.contains("--code-len"), "{err}");
    let out = run(bin("pct-enc").arg(SAMPLE).arg("-o").arg(dir.path().join("x.pct")).args([
        "--no-learned",
        "--code-len",
        "9",
    ]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--no-learned") && err.contains("--code-len"), "{err}");
}

#[test]
fn merging_duplicates_keeps_one_point_per_cell_and_stays_direct() {
    let dir = tmp();
    let (pct, ply) = (dir.path().join("m.pct"), dir.path().join("m.ply"));
    // Without refinement, so that each decoded point is its cell's centre (checked below).
    let out = ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).args([
        "--precision",
        "0.2",
        "--merge-duplicates",
        "--no-refine",
    ]));
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(msg.contains("kept after merging duplicates"), "{msg}");
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    // With merging, direct coding beats the shipped models (doc/learned.md): no model by default.
    assert!(info.contains("model hash:      none"), "{info}");
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&ply));
    let kept = points(&ply, Format::Ply);
    assert!(kept > 0 && kept < sample_points() * 3 / 4, "{kept} of {} points kept", sample_points());
    // Still one point per occupied 20 cm cell: none closer than a step on every axis.
    let cloud = read(&std::fs::read(&ply).unwrap(), Format::Ply, &Budget::new(Limits::default())).unwrap();
    let mut cells: Vec<[i64; 3]> =
        cloud.positions.iter().map(|p| std::array::from_fn(|a| (p[a] / 0.2).round() as i64)).collect();
    cells.sort_unstable();
    cells.dedup();
    assert_eq!(cells.len(), kept, "no two decoded points share a cell");
}

#[test]
fn merged_files_carry_a_density_table_that_pct_dec_applies() {
    let dir = tmp();
    let (pct, ply, plain) = (dir.path().join("d.pct"), dir.path().join("d.ply"), dir.path().join("p.ply"));
    let out = ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).args(["--precision", "0.3", "--merge-duplicates"]));
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(msg.contains("coded after merging duplicates; the density table decodes about the input's count"), "{msg}");
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    assert!(info.contains("refinement:      filter 3") && info.contains("density:         "), "{info}");
    assert!(info.contains("range bins around "), "{info}");
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&ply));
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&plain).arg("--no-refine"));
    let (dense, coded, input) = (points(&ply, Format::Ply), points(&plain, Format::Ply), sample_points());
    // One point a merged cell without the table; about the input's count with it.
    assert!(coded * 2 < input, "{coded} of {input}");
    assert!(dense * 10 > input * 8 && dense * 10 < input * 12, "{dense} decoded for {input} input points");
}

#[test]
fn a_killed_encoder_leaves_no_partial_file() {
    let dir = tmp();
    let input = dir.path().join("big.bin");
    // 1.5 M points: long enough to be killed while it works on most machines.
    let mut bytes = Vec::with_capacity(1_500_000 * 16);
    let mut seed = 9u64;
    for _ in 0..1_500_000 * 4 {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        bytes.extend_from_slice(&(((seed >> 40) as f32) / 1e5).to_le_bytes());
    }
    std::fs::write(&input, &bytes).unwrap();
    let out = dir.path().join("big.pct");
    let mut child = bin("pct-enc").arg(&input).arg("-o").arg(&out).args(["--threads", "1"]).spawn().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(150));
    let _ = child.kill(); // SIGKILL: no destructor, no cleanup code runs
    let _ = child.wait();
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    // Either the kill came first and nothing was written, or the run finished with a whole file;
    // never a partial file or a leftover temporary.
    if out.exists() {
        let bytes = std::fs::read(&out).unwrap();
        let d = pct::codec::decode(&bytes, &Default::default()).expect("a complete file");
        assert_eq!(d.cloud.len(), 1_500_000);
        assert_eq!(names.len(), 2, "{names:?}");
    } else {
        assert_eq!(names, ["big.bin"], "{names:?}");
    }
}

#[test]
fn model_files_on_the_command_line() {
    let dir = tmp();
    let pct = dir.path().join("m.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct).args([
        "--model",
        "models/pct-gin-l9.pctm",
        "--precision",
        "0.3",
    ]));
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("m.ply")).args(["--model", "models/pct-gin-l9.pctm"]));
    let junk = dir.path().join("junk.pctm");
    std::fs::write(&junk, b"not a model").unwrap();
    let err = misused(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("j.ply")).arg("--model").arg(&junk));
    assert!(err.contains("junk.pctm"), "{err}");
    assert!(!dir.path().join("j.ply").exists());
}

#[test]
fn pct_dec_region_writes_the_points_inside_only() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    let orig = read(&std::fs::read(&fixture).unwrap(), Format::Las, &Budget::new(Limits::default())).unwrap();
    let dir = tmp();
    let pct = dir.path().join("t.pct");
    ok(bin("pct-enc").arg(&fixture).arg("-o").arg(&pct).args(["--precision", "0.01"]));
    let (lo, hi) = orig.bounds().unwrap();
    // pct-info --chunks gives each chunk's box in the file's coordinates, to choose regions by.
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct).arg("--chunks")).stdout).unwrap();
    let line = info.lines().find(|l| l.trim_start().starts_with("0  byte")).unwrap();
    let words: Vec<&str> = line.split_whitespace().collect();
    for (a, axis) in ["x", "y", "z"].iter().enumerate() {
        let at = words.iter().position(|w| w == axis).unwrap();
        let (from, to) = words[at + 1].split_once("..").unwrap();
        let (from, to): (f64, f64) = (from.parse().unwrap(), to.parse().unwrap());
        assert!(from <= lo[a] + 0.001 && hi[a] <= to, "{axis}: {line}");
    }
    let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let inside = |p: &[f64; 3]| lo[0] <= p[0] && p[0] <= mid[0] && lo[1] <= p[1] && p[1] <= mid[1];
    let region = format!("{},{},{},{}", lo[0], lo[1], mid[0], mid[1]);
    let out = dir.path().join("part.las");
    let dec = ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out).args(["--region", &region]));
    let part = read(&std::fs::read(&out).unwrap(), Format::Las, &Budget::new(Limits::default())).unwrap();
    let want = orig.positions.iter().filter(|p| inside(p)).count();
    assert!(want > 50 && want < orig.len() - 50, "{want} of {}", orig.len());
    assert_eq!(part.len(), want);
    assert!(part.positions.iter().all(inside));
    assert_eq!(part.classification.as_ref().map(Vec::len), Some(want));
    let said = String::from_utf8_lossy(&dec.stderr);
    assert!(said.contains(&format!("{want} points lie in the region (1 of the file's 1 chunks decoded)")), "{said}");
    // A 3D region, given with negative numbers, and one beside the tile: an empty, valid cloud.
    let out = dir.path().join("none.ply");
    let beside = format!("{},{},-1e9,{},{},1e9", hi[0] + 100.0, lo[1], hi[0] + 200.0, hi[1]);
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out).args(["--region", &beside]));
    assert_eq!(points(&out, Format::Ply), 0);
    // Regions that are not: each error names what is wrong, and no output is left.
    for (bad, says) in [
        ("1,2,3", "xmin,ymin,xmax,ymax"),
        ("1,2,x,4", "not \"1,2,x,4\""),
        ("0,5,1,4", "ymin 5 is above ymax 4"),
        ("0,0,NaN,1,1,1", "zmin is NaN"),
    ] {
        let out = dir.path().join("bad.ply");
        let err = misused(bin("pct-dec").arg(&pct).arg("-o").arg(&out).args(["--region", bad]));
        assert!(err.contains(says), "{bad}: {err}");
        assert!(!out.exists());
    }
}

#[test]
fn colours_of_a_ply_scan_survive_every_coloured_format() {
    // A PLY scan with 8-bit colours, as photogrammetry and mobile-mapping tools write them.
    let dir = tmp();
    let src = dir.path().join("scan.ply");
    let mut text = String::from(
        "ply\nformat ascii 1.0\nelement vertex 200\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
    );
    for i in 0..200 {
        let (x, y) = ((i % 20) as f64 * 0.05, (i / 20) as f64 * 0.05);
        text += &format!("{x} {y} {} {} {} {}\n", 0.1 * x, (i * 7) % 256, (i * 3) % 256, 255 - i % 256);
    }
    std::fs::write(&src, text).unwrap();
    let colours = |path: &Path, format: Format| {
        let c = read(&std::fs::read(path).unwrap(), format, &Budget::new(Limits::default())).unwrap();
        let mut v: Vec<([i64; 3], [u16; 3])> = (0..c.len())
            .map(|i| (c.positions[i].map(|x| (x / 0.001).round() as i64), c.colour.as_ref().unwrap()[i]))
            .collect();
        v.sort();
        v
    };
    let want = colours(&src, Format::Ply);
    let pct = dir.path().join("scan.pct");
    ok(bin("pct-enc").arg(&src).arg("-o").arg(&pct).args(["--precision", "0.001", "--no-refine"]));
    let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
    // A grid file with colours: 1.6, and 1.17 for its trained direct contexts (spec §8.3.8).
    assert!(info.contains(".pct 1.17") && info.contains("colour:          yes, 8 bits a channel"), "{info}");
    assert!(info.contains("  blue                                    56..=255\n"), "{info}");
    for (ext, format) in [("ply", Format::Ply), ("pcd", Format::Pcd), ("las", Format::Las), ("laz", Format::Laz)] {
        let out = dir.path().join(format!("back.{ext}"));
        let dec = ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out));
        let said = stderr(&dec);
        // One line saying where the points went, and no note of anything lost.
        assert!(said.contains(&format!("-> {}: ", out.display())), "{ext}: {said}");
        assert!(
            !said.contains("not written") && !said.contains("high bytes") && !said.contains("warning"),
            "{ext}: {said}"
        );
        assert_eq!(colours(&out, format), want, "{ext}");
    }
    let ply = std::fs::read(dir.path().join("back.ply")).unwrap();
    assert!(String::from_utf8_lossy(&ply).contains("property uchar red"), "8-bit colours stay 8-bit");
    // Without colour: a 1.5 reader's file, and the decoded cloud has none.
    let plain = dir.path().join("plain.pct");
    let enc = ok(bin("pct-enc").arg(&src).arg("-o").arg(&plain).args(["--precision", "0.001", "--max-version", "1.5"]));
    assert!(String::from_utf8_lossy(&enc.stderr).contains("colours are not kept (--max-version 1.5)"));
    let info = String::from_utf8(ok(bin("pct-info").arg(&plain)).stdout).unwrap();
    assert!(info.contains(".pct 1.1") && info.contains("colour:          no"), "{info}");
}

/// Copies of the sample under `dir` with these names.
fn sample_copies(dir: &Path, names: &[&str]) -> Vec<PathBuf> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE);
    names
        .iter()
        .map(|n| {
            let p = dir.join(n);
            std::fs::copy(&src, &p).unwrap();
            p
        })
        .collect()
}

#[test]
fn several_inputs_beside_or_into_a_directory() {
    let dir = tmp();
    let inputs = sample_copies(dir.path(), &["a.bin", "b.bin"]);
    let single = dir.path().join("single.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&single).arg("--precision").arg("0.05"));
    let want = std::fs::read(&single).unwrap();

    // No -o: each beside its input, as NAME.pct, the same bytes as a single encoding.
    let out = ok(bin("pct-enc").args(&inputs).arg("--precision").arg("0.05"));
    for name in ["a.pct", "b.pct"] {
        assert_eq!(std::fs::read(dir.path().join(name)).unwrap(), want, "{name}");
    }
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("2 files: ") && err.contains(&format!("{} points", 2 * sample_points())), "{err}");

    // -o DIR/ that does not exist yet: created, NAME.pct inside.
    let archive = dir.path().join("archive");
    ok(bin("pct-enc").args(&inputs).arg("-o").arg(format!("{}/", archive.display())).arg("--precision").arg("0.05"));
    for name in ["a.pct", "b.pct"] {
        assert_eq!(std::fs::read(archive.join(name)).unwrap(), want, "{name}");
    }

    // pct-dec into a directory with --format, and beside its inputs in the format each file was
    // made from (KITTI .bin here), which must not clobber an existing file without --force.
    let decoded = dir.path().join("decoded");
    std::fs::create_dir(&decoded).unwrap();
    let pcts = [archive.join("a.pct"), archive.join("b.pct")];
    ok(bin("pct-dec").args(&pcts).arg("-o").arg(&decoded).arg("--format").arg("ply"));
    ok(bin("pct-dec").args(&pcts));
    for stem in ["a", "b"] {
        assert_eq!(points(&decoded.join(format!("{stem}.ply")), Format::Ply), sample_points());
        assert_eq!(points(&archive.join(format!("{stem}.bin")), Format::Kitti), sample_points());
    }
    let err = fails(bin("pct-dec").args(&pcts));
    assert!(err.contains("already exists (pass --force to overwrite)"), "{err}");
    assert!(err.contains("2 of 2 inputs failed"), "{err}");
    ok(bin("pct-dec").args(&pcts).arg("--force"));
}

#[test]
fn a_failed_input_leaves_the_others_written_and_no_output_of_its_own() {
    let dir = tmp();
    let mut inputs = sample_copies(dir.path(), &["a.bin", "c.bin"]);
    let bad = dir.path().join("b.bin");
    std::fs::write(&bad, [0u8; 20]).unwrap(); // not a multiple of 16 bytes
    inputs.insert(1, bad);
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let err = fails(bin("pct-enc").args(&inputs).arg("-o").arg(&out).arg("--quiet"));
    assert!(err.contains("b.bin: malformed KITTI .bin file"), "{err}");
    assert!(err.contains("1 of 3 inputs failed"), "{err}");
    assert!(out.join("a.pct").exists() && out.join("c.pct").exists());
    assert!(!out.join("b.pct").exists());
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 2, "no temporary file is left behind");

    let err =
        fails(bin("pct-dec").arg(out.join("a.pct")).arg(&inputs[1]).arg("-o").arg(&out).arg("--format").arg("ply"));
    assert!(err.contains("b.bin: not a .pct file: magic bytes"), "{err}");
    assert!(out.join("a.ply").exists() && !out.join("b.ply").exists());
}

#[test]
fn several_inputs_refuse_what_cannot_be_named() {
    let dir = tmp();
    let inputs = sample_copies(dir.path(), &["a.bin", "b.bin"]);
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let twin = sample_copies(&sub, &["a.bin"]).remove(0);

    let err = misused(bin("pct-enc").args(&inputs).arg("-o").arg(dir.path().join("x.pct")));
    assert!(err.contains("2 inputs need a directory"), "{err}");
    let err = misused(bin("pct-enc").args(&inputs).arg("-o").arg("-"));
    assert!(err.contains("-o - (stdout) takes a single input, not 2"), "{err}");
    let err = misused(bin("pct-enc").arg(&inputs[0]).arg("-").arg("-o").arg(&sub));
    assert!(err.contains("- (stdin) can only be the single input"), "{err}");
    let err = misused(bin("pct-enc").arg("-").stdin(Stdio::null()));
    assert!(err.contains("stdin has no name to derive an output from"), "{err}");

    // Two inputs of the same name into one directory: an error before anything is written, and
    // the directory is not created.
    let into = dir.path().join("into");
    let err = misused(bin("pct-enc").arg(&inputs[0]).arg(&twin).arg("-o").arg(format!("{}/", into.display())));
    assert!(err.contains("would both be written to") && err.contains("a.pct"), "{err}");
    assert!(!into.exists());
    assert!(!dir.path().join("a.pct").exists());
}

// ---- What a user trips over (issue 16): one test per case ----

/// Writes KITTI records `x, y, z, reflectance`.
fn write_kitti(path: &Path, points: impl IntoIterator<Item = [f32; 4]>) {
    let bytes: Vec<u8> = points.into_iter().flatten().flat_map(f32::to_le_bytes).collect();
    std::fs::write(path, bytes).unwrap();
}

/// The sample's positions with KITTI-style reflectances: hundredths 0.00..=0.99.
fn kitti_like(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)).unwrap();
    let sweep = read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap();
    let reflectance: Vec<f32> = (0..sweep.len()).map(|i| (i % 100) as f32 / 100.0).collect();
    let records = sweep.positions.iter().zip(&reflectance).map(|(p, &r)| [p[0] as f32, p[1] as f32, p[2] as f32, r]);
    write_kitti(path, records);
    reflectance
}

fn distinct(values: &[f32]) -> usize {
    let mut bits: Vec<u32> = values.iter().map(|v| v.to_bits()).collect();
    bits.sort_unstable();
    bits.dedup();
    bits.len()
}

#[test]
fn a_kitti_sweep_decoded_to_las_keeps_its_reflectances_and_gets_them_back_as_bin() {
    let dir = tmp();
    let (sweep, pct) = (dir.path().join("kitti.bin"), dir.path().join("kitti.pct"));
    let reflectance = kitti_like(&sweep);
    ok(bin("pct-enc").arg(&sweep).arg("-o").arg(&pct));
    for (ext, format) in [("las", Format::Las), ("laz", Format::Laz)] {
        let out = dir.path().join(format!("kitti.{ext}"));
        let said = stderr(&ok(bin("pct-dec").arg(&pct).arg("-o").arg(&out)));
        assert!(said.contains("reflectances in [0, 1] are written as LAS intensities round(r x 65535)"), "{said}");
        let las = read(&std::fs::read(&out).unwrap(), format, &Budget::new(Limits::default())).unwrap();
        let intensity = las.intensity.unwrap();
        assert!(distinct(&intensity) >= 50, "{ext}: {} distinct intensities", distinct(&intensity));
        assert_eq!(intensity.iter().copied().fold(0.0, f32::max), 64880.0, "{ext}: 0.99 x 65535, rounded");
    }
    // And back: the LAS file encoded and decoded to .bin gives reflectances in [0, 1] again.
    let (las_pct, back) = (dir.path().join("las.pct"), dir.path().join("back.bin"));
    ok(bin("pct-enc").arg(dir.path().join("kitti.las")).arg("-o").arg(&las_pct));
    let said = stderr(&ok(bin("pct-dec").arg(&las_pct).arg("-o").arg(&back)));
    assert!(said.contains("LAS intensities 0..65535 are written as KITTI reflectances i / 65535"), "{said}");
    let back = read(&std::fs::read(&back).unwrap(), Format::Kitti, &Budget::new(Limits::default())).unwrap();
    let (mut want, mut got) = (reflectance.clone(), back.intensity.unwrap());
    want.sort_by(f32::total_cmp);
    got.sort_by(f32::total_cmp);
    let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst <= 0.5 / 65535.0 + 1e-7, "reflectances back within half a LAS step: {worst}");
    // A sweep with Ouster's reflectivity 0..255 is written to LAS as it is, without a note.
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(dir.path().join("ouster.pct")));
    let said = stderr(&ok(bin("pct-dec").arg(dir.path().join("ouster.pct")).arg("-o").arg(dir.path().join("o.las"))));
    assert!(!said.contains("reflectances"), "{said}");
}

#[test]
fn a_directory_input_is_named_as_one() {
    let dir = tmp();
    let d = dir.path().join("d.bin");
    std::fs::create_dir(&d).unwrap();
    let err = fails(bin("pct-enc").arg(&d).arg("-o").arg(dir.path().join("x.pct")));
    assert!(err.contains("d.bin: is a directory, not a file") && !err.contains("os error"), "{err}");
    let p = dir.path().join("p.pct");
    std::fs::create_dir(&p).unwrap();
    let err = fails(bin("pct-dec").arg(&p).arg("-o").arg(dir.path().join("x.ply")));
    assert!(err.contains("p.pct: is a directory"), "{err}");
    let err = fails(bin("pct-info").arg(&p));
    assert!(err.contains("p.pct: is a directory"), "{err}");
}

#[test]
fn pct_info_takes_several_files_and_prints_json() {
    let dir = tmp();
    let (a, b) = (dir.path().join("a.pct"), dir.path().join("b.pct"));
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&a));
    let las = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    // The grid (before the records layout of 1.14), whose voxel modes pct-info lists.
    ok(bin("pct-enc").arg(&las).arg("-o").arg(&b).args(["--no-scan", "--max-version", "1.11"]));
    let text = String::from_utf8(ok(bin("pct-info").arg(&a).arg(&b)).stdout).unwrap();
    assert!(text.contains(&format!("file:            {}\n", a.display())), "{text}");
    assert!(text.contains(&format!("file:            {}\n", b.display())), "{text}");
    assert!(
        text.contains(&format!("points:          {}\n", sample_points())) && text.contains("points:          1065\n")
    );
    let json = String::from_utf8(ok(bin("pct-info").arg("--json").arg(&a).arg(&b)).stdout).unwrap();
    assert!(json.starts_with("[{\"file\":") && json.ends_with("}]\n"), "{json}");
    assert_eq!(json.matches("\"format_version\":\"1.").count(), 2, "{json}");
    assert!(json.contains(&format!("\"points\":{},", sample_points())) && json.contains("\"points\":1065,"), "{json}");
    assert!(json.contains("\"class\":2,\"name\":\"ground\",\"points\":276"), "{json}");
    assert!(json.contains("\"voxel_modes\":{\"direct\":"), "{json}");
    // Brackets balance outside strings: one well-formed array.
    let (mut depth, mut in_string, mut escaped) = (0i32, false, false);
    for c in json.chars() {
        match c {
            _ if escaped => escaped = false,
            '\\' if in_string => escaped = true,
            '"' => in_string = !in_string,
            '[' | '{' if !in_string => depth += 1,
            ']' | '}' if !in_string => depth -= 1,
            _ => {}
        }
        assert!(depth >= 0, "{json}");
    }
    assert_eq!((depth, in_string), (0, false), "{json}");
    // A file that cannot be read: an object with its error, the others still listed, exit 1.
    let out = run(bin("pct-info").arg("--json").arg(&a).arg(dir.path().join("missing.pct")));
    assert_eq!(out.status.code(), Some(1));
    let json = String::from_utf8(out.stdout).unwrap();
    assert!(json.contains("missing.pct\",\"error\":\"") && json.contains("\"points\":"), "{json}");
}

#[test]
fn version_names_the_binary_the_format_versions_and_the_embedded_models() {
    let newest = format!("1.{}", pct::container::raw::VERSION_MINOR);
    for name in BINARIES {
        let v = String::from_utf8(ok(bin(name).arg("--version")).stdout).unwrap();
        assert!(v.contains(&format!("({name})")), "{v}");
        assert!(v.contains(&format!("writes 1.1 to {newest}")) && v.contains(&format!("reads 1.0 to {newest}")), "{v}");
        for m in pct::learned::embedded_models() {
            assert!(v.contains(&format!("{} (code length {}) sha256 {}", m.name, m.code_len, m.sha256_hex)), "{v}");
        }
    }
}

#[test]
fn a_utm_tile_written_as_float32_warns_with_the_error_it_gets() {
    let dir = tmp();
    let tile = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/spec/utm-las.pct");
    let exact = dir.path().join("u.ply");
    ok(bin("pct-dec").arg(&tile).arg("-o").arg(&exact));
    let exact = read(&std::fs::read(&exact).unwrap(), Format::Ply, &Budget::new(Limits::default())).unwrap();
    for (ext, format) in [("bin", Format::Kitti), ("pcd", Format::Pcd)] {
        let out = dir.path().join(format!("u.{ext}"));
        let said = stderr(&ok(bin("pct-dec").arg(&tile).arg("-o").arg(&out)));
        let f32 = read(&std::fs::read(&out).unwrap(), format, &Budget::new(Limits::default())).unwrap();
        let error = exact
            .positions
            .iter()
            .zip(&f32.positions)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0, f64::max);
        // The bar: within 2 cm, or a warning saying how far (as this tile needs).
        assert!(error > 0.02 - 1e-9, "this tile's float32 error is {error} m");
        let warning = format!("stores coordinates as float32, which moves these by up to {:.1} cm", error * 100.0);
        assert!(said.contains("warning:") && said.contains(&warning), "{ext}: {error} m: {said}");
        assert!(said.contains("--force-float32"), "{said}");
        let quiet = stderr(&ok(bin("pct-dec").arg(&tile).arg("-o").arg(&out).args(["--force", "--force-float32"])));
        assert!(!quiet.contains("float32"), "{quiet}");
    }
    // A sensor-centred sweep loses micrometres in float32: no warning.
    let pct = dir.path().join("s.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    let said = stderr(&ok(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("s.bin"))));
    assert!(!said.contains("float32"), "{said}");
}

/// The LAS fixture with its first point made return 6 of 6 (3 bits each in point format 3).
fn las_with_return_6_of_6(path: &Path) {
    let mut las = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las")).unwrap();
    let points_at = u32::from_le_bytes(las[96..100].try_into().unwrap()) as usize;
    assert_eq!(las[104], 3, "point format 3");
    let flags = &mut las[points_at + 14];
    *flags = (*flags & 0xc0) | 6 << 3 | 6;
    std::fs::write(path, las).unwrap();
}

#[test]
fn a_las_tile_with_return_6_of_6_decodes_to_laz() {
    let dir = tmp();
    let (tile, pct, laz) = (dir.path().join("r6.las"), dir.path().join("r6.pct"), dir.path().join("r6.laz"));
    las_with_return_6_of_6(&tile);
    let orig = read(&std::fs::read(&tile).unwrap(), Format::Las, &Budget::new(Limits::default())).unwrap();
    assert_eq!(orig.returns.as_ref().unwrap()[0], [6, 6]);
    ok(bin("pct-enc").arg(&tile).arg("-o").arg(&pct));
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(&laz));
    let back = read(&std::fs::read(&laz).unwrap(), Format::Laz, &Budget::new(Limits::default())).unwrap();
    let mut want = orig.returns.unwrap();
    let mut got = back.returns.unwrap();
    want.sort_unstable();
    got.sort_unstable();
    assert_eq!(got, want);
}

#[test]
fn output_paths_that_cannot_work_are_named_in_words() {
    let dir = tmp();
    // A missing output directory: named, not the temporary file.
    let err = fails(bin("pct-enc").arg(SAMPLE).arg("-o").arg(dir.path().join("nodir/sub/a.pct")));
    // (The temporary would be `.a.pct.XXXXXX.tmp`.)
    assert!(err.contains("nodir/sub does not exist") && !err.contains(".a.pct.") && !err.contains("os error"), "{err}");
    let pct = dir.path().join("s.pct");
    ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&pct));
    let err = fails(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("nodir/a.ply")));
    assert!(err.contains("nodir does not exist") && !err.contains(".a.ply."), "{err}");
    // -o FILE/ where FILE is a file: a usage error, before anything is read.
    let file = dir.path().join("FILE");
    std::fs::write(&file, b"x").unwrap();
    let err = misused(bin("pct-enc").arg(SAMPLE).arg("-o").arg(format!("{}/", file.display())));
    assert!(err.contains("FILE exists and is not a directory") && !err.contains("os error"), "{err}");
}

#[test]
fn inputs_that_are_no_point_cloud_say_so() {
    let dir = tmp();
    let out = dir.path().join("o.pct");
    let empty = dir.path().join("empty.bin");
    std::fs::write(&empty, b"").unwrap();
    let err = fails(bin("pct-enc").arg(&empty).arg("-o").arg(&out));
    assert!(err.contains("empty.bin: empty input: 0 points"), "{err}");
    assert!(!out.exists());
    // Text renamed .bin, of a size that is a multiple of 16.
    let text = dir.path().join("text.bin");
    std::fs::write(&text, "1.0 2.0 3.0 0.5\n".repeat(1000)).unwrap();
    let err = fails(bin("pct-enc").arg(&text).arg("-o").arg(&out));
    assert!(err.contains("does not look like a KITTI sweep: it is text"), "{err}");
    // Letters read as floats: coordinates far beyond any on Earth.
    let far = dir.path().join("far.bin");
    write_kitti(&far, [[1.0, 2.0, 3.6e36, 0.5], [0.0, 0.0, 0.0, 0.1]]);
    let err = fails(bin("pct-enc").arg(&far).arg("-o").arg(&out));
    assert!(err.contains("does not look like a KITTI sweep (coordinates up to 3.6e36 m)"), "{err}");
    assert!(!out.exists());
}

#[test]
fn options_are_checked_once_before_any_input_is_read() {
    let dir = tmp();
    let inputs = sample_copies(dir.path(), &["a.bin", "b.bin"]);
    let out = dir.path().join("out");
    // A precision no voxel can hold: named as --precision (not --voxel-size, which was not set),
    // said once, exit 2, and -o DIR/ not created.
    let err =
        misused(bin("pct-enc").args(&inputs).arg("-o").arg(format!("{}/", out.display())).args(["--precision", "1e9"]));
    assert_eq!(err.matches("error:").count(), 1, "{err}");
    assert!(err.contains("--precision 1000000000 m") && !err.contains("voxel-size 8"), "{err}");
    assert!(!out.exists(), "no output directory for a run that cannot start");
    let err = misused(bin("pct-enc").arg(&inputs[0]).args(["--voxel-size", "1e9"]));
    assert!(err.contains("--voxel-size 1000000000 m is"), "{err}");
    // --precision -1 is read as a value and refused in words.
    for precision in [["--precision", "-1"], ["--precision", "0"]] {
        let err = misused(bin("pct-enc").arg(&inputs[0]).args(precision));
        assert!(err.contains("must be a positive number of metres"), "{err}");
    }
    let err = misused(bin("pct-eval").arg(&inputs[0]).args(["--precision", "-1"]));
    assert!(err.contains("must be a positive number of metres"), "{err}");
    // --code-len of no embedded model: the code lengths there are, each once.
    let err = misused(bin("pct-enc").arg(&inputs[0]).args(["--code-len", "7"]));
    assert!(err.contains("this build has 9, 18, 36, 72") && !err.contains('['), "{err}");
    // pct-dec: --region and --model once, before any input.
    let err = misused(bin("pct-dec").arg("a.pct").arg("b.pct").args(["--region", "1,2,3"]));
    assert_eq!(err.matches("--region").count(), 1, "{err}");
    let err = misused(bin("pct-dec").arg("a.pct").arg("b.pct").args(["--model", "no/such.pctm"]));
    assert!(err.contains("--model no/such.pctm: no such file or directory"), "{err}");
    assert!(!dir.path().join("a.pct").exists());
}

#[test]
fn exit_statuses_are_0_1_2_everywhere_and_listed_in_help() {
    let dir = tmp();
    for name in BINARIES {
        let help = String::from_utf8(ok(bin(name).arg("--help")).stdout).unwrap();
        assert!(help.contains("Exit status: 0 success; 1 ") && help.contains("2 bad usage"), "{name}: {help}");
        misused(bin(name).arg("--no-such-option"));
        misused(&mut bin(name)); // no input
    }
    let missing = dir.path().join("missing.pct");
    fails(bin("pct-dec").arg(&missing));
    fails(bin("pct-info").arg(&missing));
    fails(bin("pct-eval").arg(dir.path().join("missing.bin")));
}

#[test]
fn a_wrong_model_is_named_and_a_missing_one_asks_for_model() {
    use pct::learned::{format, ModelConfig, ModelFile};
    let dir = tmp();
    // A file made with a model that is not embedded (random weights), learned voxels forced.
    let model = format::write(&ModelFile::random(ModelConfig::paper(9), 7)).unwrap();
    let model_path = dir.path().join("random.pctm");
    std::fs::write(&model_path, &model).unwrap();
    let model = std::sync::Arc::new(pct::learned::Model::from_bytes(&model).unwrap());
    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)).unwrap();
    let cloud = read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap();
    let opts = pct::codec::EncodeOptions {
        step: 0.3,
        learned: Some(model.clone()),
        rd_lambda: 1e6,
        scan: false,
        ..Default::default()
    };
    let pct = dir.path().join("r.pct");
    std::fs::write(&pct, pct::codec::encode(&cloud, &opts).unwrap()).unwrap();
    let hash = pct::learned::hash_hex(&model.hash());
    let err = fails(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("a.ply")));
    assert!(err.contains(&hash) && err.contains("pass --model FILE"), "{err}");
    let other = "models/pct-gin-l9.pctm";
    let err = fails(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("b.ply")).args(["--model", other]));
    assert!(err.contains(&format!("--model {other} is another model (hash ")), "{err}");
    assert!(!err.contains("pass --model"), "{err}");
    ok(bin("pct-dec").arg(&pct).arg("-o").arg(dir.path().join("c.ply")).arg("--model").arg(&model_path));
}

#[test]
fn a_batch_rerun_without_force_says_the_old_outputs_are_intact() {
    let dir = tmp();
    let inputs = sample_copies(dir.path(), &["a.bin", "b.bin"]);
    ok(bin("pct-enc").args(&inputs));
    let before = std::fs::read(dir.path().join("a.pct")).unwrap();
    let err = fails(bin("pct-enc").args(&inputs));
    assert!(err.contains("2 of 2 inputs failed") && err.contains("is as it was"), "{err}");
    assert_eq!(std::fs::read(dir.path().join("a.pct")).unwrap(), before);
}

#[test]
fn the_encoder_says_every_lossy_choice() {
    let dir = tmp();
    let out = dir.path().join("o.pct");
    let enc =
        |input: &Path, extra: &[&str]| stderr(&ok(bin("pct-enc").arg(input).arg("-o").arg(&out).arg("-f").args(extra)));
    // NaN intensities.
    let nan = dir.path().join("nan.bin");
    write_kitti(&nan, (0..100).map(|i| [i as f32 * 0.1, 1.0, 2.0, if i % 10 == 0 { f32::NAN } else { 0.5 }]));
    let said = enc(&nan, &[]);
    assert!(said.contains("10 intensities are NaN or infinite: they are coded as 0.5"), "{said}");
    // One outlier makes the intensity grid coarse: 100 distinct values are not all kept.
    let outlier = dir.path().join("outlier.bin");
    write_kitti(
        &outlier,
        (0..1000).map(|i| [i as f32 * 0.01, 1.0, 2.0, if i == 0 { 1000.0 } else { (i % 100) as f32 / 100.0 }]),
    );
    let said = enc(&outlier, &[]);
    assert!(said.contains("intensities are not kept exactly") && said.contains("101 distinct values become"), "{said}");
    // Without the outlier the same values are kept exactly: nothing said.
    let plain = dir.path().join("plain.bin");
    write_kitti(&plain, (0..1000).map(|i| [i as f32 * 0.01, 1.0, 2.0, (i % 100) as f32 / 100.0]));
    let said = enc(&plain, &[]);
    assert!(!said.contains("note"), "{said}");
    // Dropped attributes: --no-intensity is not reported as kept.
    let said = enc(&plain, &["--no-intensity"]);
    assert!(said.contains("the points' intensities are not kept (--no-intensity)"), "{said}");
    let las = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    let said = enc(&las, &["--no-intensity"]);
    assert!(
        said.contains("positions, classification,") && said.contains("the points' intensity are not (--no-intensity)"),
        "{said}"
    );
    let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
    assert!(info.contains("intensity:       no"), "{info}");
}

#[test]
fn the_encoder_counts_the_voxels_of_each_mode_when_a_model_is_offered() {
    let dir = tmp();
    let out = dir.path().join("m.pct");
    let said = stderr(&ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&out).args([
        "--precision",
        "0.3",
        "--code-len",
        "9",
        "--no-scan",
    ])));
    let line = said.lines().find(|l| l.contains("voxels by mode:")).unwrap_or_else(|| panic!("{said}"));
    let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
    let voxels = info.lines().find(|l| l.starts_with("voxels:")).unwrap();
    // pct-info decodes the same counts: "voxels: N (direct: D, learned: L)".
    let counts: Vec<&str> = voxels.split(|c: char| !c.is_ascii_digit()).filter(|s| !s.is_empty()).collect();
    assert!(
        line.ends_with(&format!("{} direct, {} learned (of {})", counts[1], counts[2], counts[0])),
        "{line} / {voxels}"
    );
    let said = stderr(&ok(bin("pct-enc").arg(SAMPLE).arg("-o").arg(&out).arg("-f")));
    assert!(!said.contains("voxels by mode"), "no model, no count: {said}");
}

#[test]
fn the_decoder_prints_a_line_per_file_and_a_total() {
    let dir = tmp();
    let inputs = sample_copies(dir.path(), &["a.bin", "b.bin"]);
    ok(bin("pct-enc").args(&inputs));
    let pcts = [dir.path().join("a.pct"), dir.path().join("b.pct")];
    let said = stderr(&ok(bin("pct-dec").args(&pcts).arg("--format").arg("ply")));
    let n = sample_points();
    for stem in ["a", "b"] {
        let line = format!("{stem}.pct -> {}: {n} points (PLY), ", dir.path().join(format!("{stem}.ply")).display());
        assert!(said.contains(&line), "{said}");
    }
    assert!(said.contains(&format!("2 files: {} points, ", 2 * n)), "{said}");
    // Not a terminal: no progress bar drawn on stderr.
    assert!(!said.contains('\r') && !said.contains('\u{1b}'), "{said:?}");
    let quiet = stderr(&ok(bin("pct-dec").args(&pcts).args(["--format", "ply", "--force", "--quiet"])));
    assert!(quiet.is_empty(), "{quiet}");
}

#[test]
fn without_o_and_stdout_redirected_the_output_is_said_to_be_beside_the_input() {
    let dir = tmp();
    let input = sample_copies(dir.path(), &["in.bin"]).remove(0);
    // The test's stdout is a pipe, as `pct-enc in.bin > out.pct` makes it.
    let out = ok(bin("pct-enc").arg(&input));
    assert!(out.stdout.is_empty());
    let said = stderr(&out);
    let beside = dir.path().join("in.pct");
    assert!(
        said.contains(&format!(
            "the output is {} (beside the input), not stdout; use -o - for stdout",
            beside.display()
        )),
        "{said}"
    );
    assert!(beside.exists());
}

#[test]
fn keep_order_decodes_in_the_input_order() {
    // The HDL-32E fixture is written column after column: by default it comes back in its
    // sensor's order (spec §8.10.3), with --keep-order in its own.
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/ply/hdl32e_head4000.ply");
    let dir = tmp();
    let (pct, ply) = (dir.path().join("h.pct"), dir.path().join("h.ply"));
    let source = read(&std::fs::read(&input).unwrap(), Format::Ply, &Budget::new(Limits::default())).unwrap();
    for (flags, partition, in_order) in [
        (&[][..], "the points in their sensor's order", false),
        (&["--keep-order"][..], "the points in the input's order", true),
    ] {
        ok(bin("pct-enc").arg(&input).arg("-o").arg(&pct).arg("-f").args(flags));
        let info = String::from_utf8(ok(bin("pct-info").arg(&pct)).stdout).unwrap();
        assert!(info.lines().any(|l| l.starts_with("partition:") && l.contains(partition)), "{flags:?}: {info}");
        ok(bin("pct-dec").arg(&pct).arg("-o").arg(&ply).arg("-f"));
        let back = read(&std::fs::read(&ply).unwrap(), Format::Ply, &Budget::new(Limits::default())).unwrap();
        assert_eq!(back.len(), source.len());
        let near = |(p, q): (&[f64; 3], &[f64; 3])| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>() <= 1e-4;
        assert_eq!(source.positions.iter().zip(&back.positions).all(near), in_order, "{flags:?}");
    }
    // Without scan order, or for a LAS tile's fields (beyond scan order), the records layout:
    // also in the input's order.
    let out = dir.path().join("x.pct");
    let las = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las");
    for (input, flags) in [(&input, &["--keep-order", "--no-scan"][..]), (&las, &["--keep-order"][..])] {
        ok(bin("pct-enc").arg(input).arg("-o").arg(&out).arg("-f").args(flags));
        let info = String::from_utf8(ok(bin("pct-info").arg(&out)).stdout).unwrap();
        assert!(info.lines().any(|l| l.starts_with("partition:") && l.contains("records")), "{flags:?}: {info}");
    }
    std::fs::remove_file(&out).unwrap();
    let err = misused(bin("pct-enc").arg(&input).arg("-o").arg(&out).args(["--keep-order", "--max-version", "1.13"]));
    assert!(err.contains("--keep-order needs the records layout") && err.contains("1.14"), "{err}");
    let err = misused(bin("pct-enc").arg(&input).arg("-o").arg(&out).args(["--keep-order", "--merge-duplicates"]));
    assert!(err.contains("--keep-order") && err.contains("--merge-duplicates"), "{err}");
    assert!(!out.exists());
}
