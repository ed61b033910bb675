//! `pct-eval`: rate, distortion and speed of the codec on a folder of sweeps.

mod common;

use clap::Parser;
use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::formats::{self, Format};
use pct::metrics::{Reference, KITTI_PSNR_PEAK};
use pct::{Budget, Limits};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Measures bits per input point, D1 and D2 PSNR (MPEG pc_error's point-to-point and
/// point-to-plane, with pc_error's `-r` peak given by --peak), Chamfer, Hausdorff and encode/decode
/// time at each precision, averaged over the input files.
///
/// Example: pct-eval ../shared/data/kitti/val --precision 0.001,0.01,0.05,0.1
#[derive(Parser)]
#[command(after_help = "Exit status: 0 success; 1 an input could not be read or coded; 2 bad usage.")]
struct Args {
    /// Files or folders of point clouds (folders: every .bin/.ply/.pcd/.las/.laz in them).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Comma-separated quantisation steps in metres.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.001,0.01,0.05,0.1",
        value_parser = common::parse_precision,
        allow_hyphen_values = true
    )]
    precision: Vec<f64>,
    /// Voxel size in metres, x,y,z [default: pct-enc's, 1,1,10 with a model, else 8,8,40].
    #[arg(long, value_delimiter = ',')]
    voxel_size: Option<Vec<f64>>,
    /// Also code intensity (in the total bpp column).
    #[arg(long)]
    intensity: bool,
    /// Also code classification and the classification flags, where the input has them (in the
    /// total bpp column).
    #[arg(long)]
    classification: bool,
    /// Also code LAS returns, where the input has them (in the total bpp column).
    #[arg(long)]
    returns: bool,
    /// Also code colours, where the input has them (in the total bpp column).
    #[arg(long)]
    colour: bool,
    /// PSNR peak p in 10 log10(3 p² / mse) of D1 and D2: pc_error's `-r` (the peers' KITTI numbers use 59.70).
    #[arg(long, default_value_t = KITTI_PSNR_PEAK)]
    peak: f64,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Also evaluate the learned transform with the embedded model of this code length.
    #[arg(long)]
    code_len: Option<usize>,
    /// Also evaluate the learned transform with this model file (instead of --code-len).
    #[arg(long, conflicts_with = "code_len")]
    model: Option<std::path::PathBuf>,
    /// Learned-mode quantisation (spec §3 `learned_quant`): centre_log2,log_scale_bits,quat_bits,code_bits.
    /// Default: the encoder's choice for the precision.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    learned_quant: Option<Vec<i32>>,
    /// Rate-distortion trade-off of the mode decision (step² per bit).
    #[arg(long, default_value_t = pct::codec::LAMBDA_PER_STEP2)]
    rd_lambda: f64,
    /// Keep one point per occupied cell (pct-enc --merge-duplicates), as G-PCC does.
    #[arg(long)]
    merge_duplicates: bool,
    /// Put every direct point back at its cell's centre: no refinement filter (spec §10.1), a file
    /// any 1.x reader decodes to the same points.
    #[arg(long)]
    no_refine: bool,
    /// Never code in scan order (spec §8.10): always the voxel grid.
    #[arg(long)]
    no_scan: bool,
    /// No part fitted on training data (pct-enc --no-learned): no refinement filter, no learned
    /// transform.
    #[arg(long, conflicts_with_all = ["code_len", "model"])]
    no_learned: bool,
    /// With --merge-duplicates, write no density table (spec §10.3): one decoded point per cell.
    #[arg(long)]
    no_density: bool,
    /// The refinement filter to offer (spec §10.1): 1, 2 or 3 [default: pct-enc's].
    #[arg(long)]
    refine_filter: Option<u8>,
    /// Target points per chunk (pct-enc's default: 32768).
    #[arg(long, default_value_t = 32768)]
    chunk_points: usize,
    /// Print one line per file too.
    #[arg(long)]
    per_file: bool,
    /// Print JSON lines instead of the table: one object per file and precision (`file`,
    /// `precision`, `bpp`, `bpp_total`, `d1_psnr`, `d2_psnr`, `mse`, `cd`, `hausdorff`, `enc_ms`,
    /// `dec_ms`, `points_ratio`), then one of the means (`mean_of`: the number of files instead
    /// of `file`). An infinite PSNR (lossless) is null.
    #[arg(long)]
    json: bool,
    /// Also write the same rows to this CSV file (`row` is `file` or `mean`).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Replace an existing --csv file.
    #[arg(long)]
    force: bool,
}

fn main() -> ExitCode {
    // Every option is checked before the first input is read.
    let (args, settings) = match common::parse_checked("pct-eval", Settings::new) {
        Ok(v) => v,
        Err(status) => return status,
    };
    match run(&args, &settings) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => common::fail("pct-eval", e),
    }
}

/// The options, parsed.
struct Settings {
    voxel_size: Option<[f64; 3]>,
    learned: Option<std::sync::Arc<pct::learned::Model>>,
    learned_quant: Option<pct::container::LearnedQuant>,
}

impl Settings {
    fn new(args: &Args) -> Result<Settings, String> {
        let voxel_size = match args.voxel_size.as_deref() {
            None => None,
            Some(&[x, y, z]) => Some([x, y, z]),
            Some(_) => return Err("--voxel-size takes x,y,z".into()),
        };
        let learned = match (args.code_len, &args.model) {
            (Some(l), _) => Some(common::embedded_model(l)?),
            (None, Some(path)) => Some(common::load_model(path)?),
            (None, None) => None,
        };
        let learned_quant = match args.learned_quant.as_deref() {
            Some(&[c, l, q, k]) => {
                let bits = |v: i32| u8::try_from(v).ok().filter(|&b| b <= pct::container::MAX_LEARNED_QUANT_BITS);
                let (Some(l), Some(q), Some(k)) = (bits(l), bits(q), bits(k)) else {
                    return Err("--learned-quant: bits must be 0..=15".into());
                };
                let max = pct::container::MAX_CENTRE_LOG2 as i32;
                let c = i8::try_from(c)
                    .ok()
                    .filter(|_| c.abs() <= max)
                    .ok_or("--learned-quant: centre_log2 in -12..=12")?;
                Some(pct::container::LearnedQuant { centre_log2: c, log_scale_bits: l, quat_bits: q, code_bits: k })
            }
            Some(_) => return Err("--learned-quant takes four numbers".into()),
            None => None,
        };
        Ok(Settings { voxel_size, learned, learned_quant })
    }
}

fn collect(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| Format::from_extension(f).is_some())
                .collect();
            v.sort();
            files.extend(v);
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        return Err("no input files".into());
    }
    Ok(files)
}

/// One file's measures at one precision, or their means over the files.
#[derive(Default, Clone)]
struct Row {
    bpp: f64,
    bpp_total: f64,
    d1_psnr: f64,
    d2_psnr: f64,
    mse: f64,
    cd: f64,
    hausdorff: f64,
    enc_ms: f64,
    dec_ms: f64,
    /// Decoded points over input points (below 1 with merging, about 1 with a density table).
    points_ratio: f64,
}

impl Row {
    /// The column names of `--json` and `--csv`, in [`Row::values`]' order.
    const NAMES: [&'static str; 10] =
        ["bpp", "bpp_total", "d1_psnr", "d2_psnr", "mse", "cd", "hausdorff", "enc_ms", "dec_ms", "points_ratio"];

    fn values(&self) -> [f64; 10] {
        [
            self.bpp,
            self.bpp_total,
            self.d1_psnr,
            self.d2_psnr,
            self.mse,
            self.cd,
            self.hausdorff,
            self.enc_ms,
            self.dec_ms,
            self.points_ratio,
        ]
    }

    fn from_values(v: [f64; 10]) -> Row {
        let [bpp, bpp_total, d1_psnr, d2_psnr, mse, cd, hausdorff, enc_ms, dec_ms, points_ratio] = v;
        Row { bpp, bpp_total, d1_psnr, d2_psnr, mse, cd, hausdorff, enc_ms, dec_ms, points_ratio }
    }

    fn add(&mut self, r: &Row) {
        let (a, b) = (self.values(), r.values());
        *self = Row::from_values(std::array::from_fn(|i| a[i] + b[i]));
    }

    fn mean(&self, n: usize) -> Row {
        Row::from_values(self.values().map(|v| v / n.max(1) as f64))
    }
}

/// A number in JSON: `null` for the infinite PSNR of a lossless reconstruction (JSON has no
/// infinity), else as Rust prints it, which reads back to the same f64.
fn json_number(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "null".into()
    }
}

fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// One line of `--json`: `{"file": NAME, ...}` for a file, `{"mean_of": N, ...}` for the means.
fn json_line(what: &Subject, step: f64, row: &Row) -> String {
    let head = match what {
        Subject::File(name) => format!("\"file\":{}", json_string(name)),
        Subject::Mean(n) => format!("\"mean_of\":{n}"),
    };
    let fields: Vec<String> =
        Row::NAMES.iter().zip(row.values()).map(|(k, v)| format!("\"{k}\":{}", json_number(v))).collect();
    format!("{{{head},\"precision\":{step},{}}}", fields.join(","))
}

/// The CSV's header: `row` is `file` or `mean` (then `file` holds the number of files).
fn csv_header() -> String {
    format!("row,file,precision,{}\n", Row::NAMES.join(","))
}

fn csv_line(what: &Subject, step: f64, row: &Row) -> String {
    let head = match what {
        Subject::File(name) if name.contains([',', '"', '\n', '\r']) => {
            format!("file,\"{}\"", name.replace('"', "\"\""))
        }
        Subject::File(name) => format!("file,{name}"),
        Subject::Mean(n) => format!("mean,{n}"),
    };
    let values: Vec<String> =
        row.values().iter().map(|&v| if v.is_finite() { format!("{v}") } else { format!("{v:?}") }).collect();
    format!("{head},{step},{}\n", values.join(","))
}

/// What a row of `--json` or `--csv` is about.
enum Subject {
    File(String),
    Mean(usize),
}

fn run(args: &Args, settings: &Settings) -> Result<(), String> {
    let files = collect(&args.inputs)?;
    // The CSV's path is checked before any work (it exists without --force, its folder does not);
    // the file appears, whole, only when every input has been measured.
    let mut csv = match &args.csv {
        Some(path) => Some((common::Output::create(path, Path::new("-"), args.force)?, csv_header())),
        None => None,
    };
    let Settings { voxel_size, ref learned, learned_quant } = *settings;
    let mut learned_voxels = [0u64; 2];
    // The paper's ratio, code numbers / 3N: l x learned pieces over 3 x input points.
    let (mut code_numbers, mut coords) = (0u64, 0u64);
    let mut clouds = Vec::new();
    for f in &files {
        let bytes = std::fs::read(f).map_err(|e| format!("{}: {e}", f.display()))?;
        let format = Format::from_extension(f).ok_or_else(|| format!("{}: unknown extension", f.display()))?;
        let mut cloud = formats::read(&bytes, format, &Budget::new(Limits::default()))
            .map_err(|e| format!("{}: {e}", f.display()))?;
        cloud.drop_non_finite();
        let reference = Reference::new(&cloud.positions);
        clouds.push((cloud, reference));
    }
    let [vx, vy, vz] = EncodeOptions { voxel_size, learned: learned.clone(), ..Default::default() }.voxel_metres();
    // With --json, stdout holds JSON lines only; the notes go to stderr.
    let note = |s: String| if args.json { eprintln!("{s}") } else { println!("{s}") };
    note(format!("{} files, voxel {vx}x{vy}x{vz} m, PSNR peak {}", files.len(), args.peak));
    if !args.json {
        println!("| precision (m) | geometry bpp | total bpp (with the attributes asked for) | D1 PSNR (dB) | D2 PSNR (dB) | MSE orig->rec (m²) | Chamfer (m²) | Hausdorff (m) | encode ms | decode ms | points decoded / input |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
    }
    for &step in &args.precision {
        let mut sum = Row::default();
        let mut scan_files = 0;
        for (f, (cloud, reference)) in files.iter().zip(&clouds) {
            let geo = EncodeOptions {
                step,
                voxel_size,
                intensity: false,
                classification: false,
                returns: false,
                flags: false,
                colour: false,
                threads: args.threads,
                learned: learned.clone(),
                rd_lambda: args.rd_lambda,
                learned_quant,
                merge_duplicates: args.merge_duplicates,
                refine: (!args.no_refine).then(|| args.refine_filter.unwrap_or(pct::codec::DEFAULT_REFINE_FILTER)),
                chunk_points: args.chunk_points,
                density: !args.no_density,
                scan: !args.no_scan,
                trained: !args.no_learned,
                ..Default::default()
            };
            let t = Instant::now();
            let bytes = encode(cloud, &geo).map_err(|e| format!("{}: {e}", f.display()))?;
            let enc_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let dec =
                decode(&bytes, &DecodeOptions { threads: args.threads, model: learned.clone(), ..Default::default() })
                    .map_err(|e| format!("{}: {e}", f.display()))?;
            let dec_ms = t.elapsed().as_secs_f64() * 1e3;
            scan_files += usize::from(dec.header.is_scan());
            learned_voxels = [learned_voxels[0] + dec.modes[0], learned_voxels[1] + dec.modes[1]];
            code_numbers += dec.learned_pieces * learned.as_ref().map_or(0, |m| m.code_len() as u64);
            coords += 3 * cloud.len() as u64;
            let intensity = args.intensity && cloud.intensity.is_some();
            let classification = args.classification && cloud.classification.is_some();
            let returns = args.returns && cloud.returns.is_some();
            let colour = args.colour && cloud.colour.is_some();
            let total = if intensity || classification || returns || colour {
                let flags = args.classification && cloud.flags.is_some();
                let with = EncodeOptions { intensity, classification, returns, flags, colour, ..geo.clone() };
                encode(cloud, &with).map_err(|e| format!("{}: {e}", f.display()))?.len()
            } else {
                bytes.len()
            };
            let (d, plane) = reference.compare(&dec.cloud.positions);
            let n = cloud.len() as f64;
            let row = Row {
                bpp: bytes.len() as f64 * 8.0 / n,
                bpp_total: total as f64 * 8.0 / n,
                d1_psnr: d.d1_psnr(args.peak),
                d2_psnr: plane.d2_psnr(args.peak),
                mse: d.mse_orig_to_rec,
                cd: d.chamfer(),
                hausdorff: d.hausdorff,
                enc_ms,
                dec_ms,
                points_ratio: dec.cloud.len() as f64 / n,
            };
            let name = Subject::File(f.display().to_string());
            if args.json {
                println!("{}", json_line(&name, step, &row));
            } else if args.per_file {
                println!(
                    "{} step {step}: {:.3} bpp, D1 {:.2} dB, D2 {:.2} dB, enc {enc_ms:.1} ms, dec {dec_ms:.1} ms",
                    f.display(),
                    row.bpp,
                    row.d1_psnr,
                    row.d2_psnr
                );
            }
            if let Some((_, text)) = &mut csv {
                text.push_str(&csv_line(&name, step, &row));
            }
            sum.add(&row);
        }
        let mean = sum.mean(files.len());
        if scan_files > 0 {
            note(format!("(files in scan order, spec §8.10: {scan_files} of {})", files.len()));
        }
        if learned.is_some() {
            let ratio = 100.0 * code_numbers as f64 / coords.max(1) as f64;
            note(format!(
                "(voxels direct / learned: {} / {}; code numbers / 3N: {ratio:.2} %)",
                learned_voxels[0], learned_voxels[1]
            ));
            learned_voxels = [0; 2];
            (code_numbers, coords) = (0, 0);
        }
        let means = Subject::Mean(files.len());
        if let Some((_, text)) = &mut csv {
            text.push_str(&csv_line(&means, step, &mean));
        }
        if args.json {
            println!("{}", json_line(&means, step, &mean));
        } else {
            println!(
                "| {step} | {:.3} | {:.3} | {:.2} | {:.2} | {:.3e} | {:.3e} | {:.4} | {:.1} | {:.1} | {:.3} |",
                mean.bpp,
                mean.bpp_total,
                mean.d1_psnr,
                mean.d2_psnr,
                mean.mse,
                mean.cd,
                mean.hausdorff,
                mean.enc_ms,
                mean.dec_ms,
                mean.points_ratio
            );
        }
    }
    if let (Some((out, text)), Some(path)) = (csv, &args.csv) {
        out.write_all(text.as_bytes(), path)?;
    }
    Ok(())
}
