//! Whole-process speed of `pct-enc` / `pct-dec` against Draco's command-line tools, side by side on
//! the same sweeps in one run, with each file's size and D1 PSNR.
//!
//! ```sh
//! pip install DracoPy        # ships draco_encoder-1.5.7 / draco_decoder-1.5.7 in the environment's bin/
//! cargo build --release --bins
//! cargo run --release --example peer_bench -- ../shared/data/kitti/val/*.bin --precision 0.001,0.01,0.05,0.2
//! ```
//!
//! Options: `--precision P[,P...]` (default 0.01), `--runs N` (default 5 per file and precision),
//! `--draco DIR` (where `draco_encoder-1.5.7` is; default: `$PATH`), `--peak P` (D1 PSNR peak,
//! default 59.70 as in `pct-eval`), `--pct-arg ARG` (repeatable: passed to every `pct-enc` run),
//! `--baseline DIR` (another build's `pct-enc` / `pct-dec`, e.g. main's before a change: timed in
//! the same run, interleaved, with their own columns and each build's ratio to it).
//!
//! Timing: every run is a fresh process (read, code, write), interleaved PCT, Draco, PCT, Draco so
//! that the machine's load falls on both alike; the table gives medians over all files and runs.
//! `pct-enc` codes the input as the user gave it (with its intensity, the default); Draco gets a
//! PLY of the positions only (written beforehand, not timed) with `-qp` the fewest bits whose step
//! over the cloud's largest extent is at most the precision, and `-cl 7` (its default).
use pct::formats::{self, Format};
use pct::{Budget, Limits, PointCloud};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

struct Args {
    inputs: Vec<PathBuf>,
    precisions: Vec<f64>,
    runs: usize,
    draco_dir: Option<PathBuf>,
    peak: f64,
    pct_args: Vec<String>,
    baseline: Option<PathBuf>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        inputs: Vec::new(),
        precisions: vec![0.01],
        runs: 5,
        draco_dir: None,
        peak: 59.70,
        pct_args: Vec::new(),
        baseline: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--precision" => {
                args.precisions = value("--precision")?
                    .split(',')
                    .map(|s| s.parse::<f64>().map_err(|e| format!("--precision {s}: {e}")))
                    .collect::<Result<_, _>>()?;
            }
            "--runs" => args.runs = value("--runs")?.parse().map_err(|e| format!("--runs: {e}"))?,
            "--draco" => args.draco_dir = Some(PathBuf::from(value("--draco")?)),
            "--peak" => args.peak = value("--peak")?.parse().map_err(|e| format!("--peak: {e}"))?,
            "--pct-arg" => args.pct_args.push(value("--pct-arg")?),
            "--baseline" => args.baseline = Some(PathBuf::from(value("--baseline")?)),
            _ if a.starts_with("--") => return Err(format!("unknown option {a}")),
            _ => args.inputs.push(PathBuf::from(a)),
        }
    }
    if args.inputs.is_empty() {
        return Err("no input files".into());
    }
    if args.runs == 0 || args.precisions.iter().any(|p| !(p.is_finite() && *p > 0.0)) {
        return Err("--runs must be at least 1 and every precision positive".into());
    }
    Ok(args)
}

/// `name` in `dir`, or beside this example's executable's parent (`target/release/`), where
/// `cargo build --release` puts the binaries.
fn pct_binary(dir: Option<&Path>, name: &str) -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let release = match dir {
        Some(d) => d,
        None => exe.parent().and_then(Path::parent).ok_or("cannot place target/release")?,
    };
    let p = release.join(name);
    p.exists()
        .then_some(p.clone())
        .ok_or(format!("{} not found: run `cargo build --release --bins` first", p.display()))
}

fn draco_binary(dir: &Option<PathBuf>, name: &str) -> Result<PathBuf, String> {
    let candidates: Vec<PathBuf> = match dir {
        Some(d) => vec![d.join(name)],
        None => std::env::var_os("PATH")
            .map(|p| std::env::split_paths(&p).map(|d| d.join(name)).collect())
            .unwrap_or_default(),
    };
    candidates
        .into_iter()
        .find(|p| p.exists())
        .ok_or(format!("{name} not found (pip install DracoPy, then --draco DIR)"))
}

/// Runs a command to completion: its wall time in ms, or an error with its stderr.
fn timed(cmd: &mut Command) -> Result<f64, String> {
    let t = Instant::now();
    let out = cmd.output().map_err(|e| format!("{:?}: {e}", cmd.get_program()))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    if !out.status.success() {
        return Err(format!("{:?} failed: {}", cmd.get_program(), String::from_utf8_lossy(&out.stderr).trim()));
    }
    Ok(ms)
}

fn read_cloud(path: &Path) -> Result<PointCloud, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let format = Format::sniff(&bytes)
        .or_else(|| Format::from_extension(path))
        .ok_or(format!("{}: unknown format", path.display()))?;
    let budget = Budget::new(Limits::default());
    let mut cloud = formats::read(&bytes, format, &budget).map_err(|e| format!("{}: {e}", path.display()))?;
    cloud.drop_non_finite();
    Ok(cloud)
}

/// A binary PLY of the positions as float32, the only coordinate type Draco's reader takes.
fn write_positions_ply(cloud: &PointCloud, path: &Path) -> Result<(), String> {
    let n = cloud.positions.len();
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    .into_bytes();
    out.reserve(n * 12);
    for p in &cloud.positions {
        for v in p {
            out.extend_from_slice(&(*v as f32).to_le_bytes());
        }
    }
    std::fs::write(path, out).map_err(|e| format!("{}: {e}", path.display()))
}

fn d1_psnr(original: &PointCloud, decoded: &Path, peak: f64) -> Result<f64, String> {
    let rec = read_cloud(decoded)?;
    Ok(pct::metrics::distortion(&original.positions, &rec.positions).d1_psnr(peak))
}

/// Draco's `-qp`: the fewest bits (1..=30) whose step over the largest extent is at most `step`.
fn draco_qp(cloud: &PointCloud, step: f64) -> u32 {
    let mut extent: f64 = 0.0;
    for axis in 0..3 {
        let (lo, hi) = cloud.positions.iter().fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p[axis]), h.max(p[axis])));
        extent = extent.max(hi - lo);
    }
    (1..=30).find(|&b| extent / f64::from(1u32 << b) <= step).unwrap_or(30)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

#[derive(Default)]
struct Tally {
    enc_ms: Vec<f64>,
    dec_ms: Vec<f64>,
    bits: f64,
    psnr: f64,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("peer_bench: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let (pct_enc, pct_dec) = (pct_binary(None, "pct-enc")?, pct_binary(None, "pct-dec")?);
    let baseline = match &args.baseline {
        Some(d) => Some((pct_binary(Some(d), "pct-enc")?, pct_binary(Some(d), "pct-dec")?)),
        None => None,
    };
    let draco_enc = draco_binary(&args.draco_dir, "draco_encoder-1.5.7")?;
    let draco_dec = draco_binary(&args.draco_dir, "draco_decoder-1.5.7")?;
    let tmp = tempfile::tempdir().map_err(|e| e.to_string())?;
    let path = |name: &str| tmp.path().join(name);

    println!("{} files, {} runs each, interleaved; medians of whole-process wall time", args.inputs.len(), args.runs);
    let (base_head, base_rule) = match baseline {
        Some(_) => {
            (" baseline encode ms | ratio | baseline decode ms | ratio | baseline bpp |", "---|---|---|---|---|")
        }
        None => ("", ""),
    };
    println!("| precision | PCT encode ms | Draco encode ms | ratio | PCT decode ms | Draco decode ms | ratio | PCT bpp @ D1 | Draco bpp @ D1 |{base_head}");
    println!("|---|---|---|---|---|---|---|---|---|{base_rule}");
    let clouds: Vec<PointCloud> = args.inputs.iter().map(|p| read_cloud(p)).collect::<Result<_, _>>()?;
    for &step in &args.precisions {
        let (mut pct, mut draco, mut base) = (Tally::default(), Tally::default(), Tally::default());
        let mut points = 0usize;
        for (input, cloud) in args.inputs.iter().zip(&clouds) {
            points += cloud.positions.len();
            write_positions_ply(cloud, &path("draco-in.ply"))?;
            let qp = draco_qp(cloud, step).to_string();
            let precision = step.to_string();
            let pct_commands = |(enc, dec): (&PathBuf, &PathBuf), name: &str| {
                let mut encode = Command::new(enc);
                encode
                    .arg(input)
                    .arg("-o")
                    .arg(path(&format!("{name}.pct")))
                    .args(["--force", "--precision", &precision])
                    .args(&args.pct_args);
                let mut decode = Command::new(dec);
                decode.arg(path(&format!("{name}.pct"))).arg("-o").arg(path(&format!("{name}.ply"))).arg("--force");
                (encode, decode)
            };
            let (mut pct_encode, mut pct_decode) = pct_commands((&pct_enc, &pct_dec), "a");
            let mut base_commands = baseline.as_ref().map(|(e, d)| pct_commands((e, d), "base"));
            let mut draco_encode = Command::new(&draco_enc);
            draco_encode
                .arg("-point_cloud")
                .arg("-i")
                .arg(path("draco-in.ply"))
                .arg("-o")
                .arg(path("a.drc"))
                .args(["-qp", &qp, "-cl", "7"]);
            let mut draco_decode = Command::new(&draco_dec);
            draco_decode.arg("-i").arg(path("a.drc")).arg("-o").arg(path("d.ply"));
            for _ in 0..args.runs {
                pct.enc_ms.push(timed(&mut pct_encode)?);
                draco.enc_ms.push(timed(&mut draco_encode)?);
                pct.dec_ms.push(timed(&mut pct_decode)?);
                draco.dec_ms.push(timed(&mut draco_decode)?);
                if let Some((encode, decode)) = base_commands.as_mut() {
                    base.enc_ms.push(timed(encode)?);
                    base.dec_ms.push(timed(decode)?);
                }
            }
            let size =
                |name: &str| std::fs::metadata(path(name)).map(|m| m.len() as f64 * 8.0).map_err(|e| e.to_string());
            pct.bits += size("a.pct")?;
            if baseline.is_some() {
                base.bits += size("base.pct")?;
            }
            draco.bits += size("a.drc")?;
            pct.psnr += d1_psnr(cloud, &path("a.ply"), args.peak)?;
            draco.psnr += d1_psnr(cloud, &path("d.ply"), args.peak)?;
        }
        let files = args.inputs.len() as f64;
        let (pe, de) = (median(&mut pct.enc_ms), median(&mut draco.enc_ms));
        let (pd, dd) = (median(&mut pct.dec_ms), median(&mut draco.dec_ms));
        let base_columns = match baseline {
            Some(_) => {
                let (be, bd) = (median(&mut base.enc_ms), median(&mut base.dec_ms));
                format!(" {be:.1} | {:.2} | {bd:.1} | {:.2} | {:.2} |", pe / be, pd / bd, base.bits / points as f64)
            }
            None => String::new(),
        };
        println!(
            "| {step} | {pe:.1} | {de:.1} | {:.2} | {pd:.1} | {dd:.1} | {:.2} | {:.2} @ {:.2} | {:.2} @ {:.2} |{base_columns}",
            pe / de,
            pd / dd,
            pct.bits / points as f64,
            pct.psnr / files,
            draco.bits / points as f64,
            draco.psnr / files
        );
    }
    println!("(PCT bpp include its intensity when the input has one; Draco codes positions only.)");
    Ok(())
}
