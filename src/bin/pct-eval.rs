//! `pct-eval`: rate, distortion and speed of the codec on a folder of sweeps.

mod common;

use clap::Parser;
use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::formats::{self, Format};
use pct::metrics::{distortion, KITTI_PSNR_PEAK};
use pct::{Budget, Limits};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Measures bits per input point, D1 PSNR, Chamfer, Hausdorff and encode/decode time of `direct`
/// mode at each precision, averaged over the input files.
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
    /// PSNR peak p in 10 log10(3 p² / mse).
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

#[derive(Default)]
struct Sums {
    n: f64,
    bpp: f64,
    bpp_total: f64,
    psnr: f64,
    mse: f64,
    chamfer: f64,
    hausdorff: f64,
    enc_ms: f64,
    dec_ms: f64,
    /// Decoded points over input points (below 1 with merging, about 1 with a density table).
    points_ratio: f64,
}

fn run(args: &Args, settings: &Settings) -> Result<(), String> {
    let files = collect(&args.inputs)?;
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
        clouds.push(cloud);
    }
    let [vx, vy, vz] = EncodeOptions { voxel_size, learned: learned.clone(), ..Default::default() }.voxel_metres();
    println!("{} files, voxel {vx}x{vy}x{vz} m, PSNR peak {}", files.len(), args.peak);
    println!("| precision (m) | geometry bpp | total bpp (with the attributes asked for) | D1 PSNR (dB) | MSE orig->rec (m²) | Chamfer (m²) | Hausdorff (m) | encode ms | decode ms | points decoded / input |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for &step in &args.precision {
        let mut s = Sums::default();
        let mut scan_files = 0;
        for (f, cloud) in files.iter().zip(&clouds) {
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
            scan_files += usize::from(dec.header.partition == pct::container::PARTITION_SCAN);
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
            let d = distortion(&cloud.positions, &dec.cloud.positions);
            let n = cloud.len() as f64;
            let (bpp, bpp_total, psnr) = (bytes.len() as f64 * 8.0 / n, total as f64 * 8.0 / n, d.d1_psnr(args.peak));
            if args.per_file {
                println!(
                    "{} step {step}: {bpp:.3} bpp, {psnr:.2} dB, enc {enc_ms:.1} ms, dec {dec_ms:.1} ms",
                    f.display()
                );
            }
            s.n += 1.0;
            s.bpp += bpp;
            s.bpp_total += bpp_total;
            s.psnr += psnr;
            s.mse += d.mse_orig_to_rec;
            s.chamfer += d.chamfer();
            s.hausdorff += d.hausdorff;
            s.enc_ms += enc_ms;
            s.dec_ms += dec_ms;
            s.points_ratio += dec.cloud.len() as f64 / n;
        }
        let n = s.n;
        if scan_files > 0 {
            println!("(files in scan order, spec §8.10: {scan_files} of {})", files.len());
        }
        if learned.is_some() {
            let ratio = 100.0 * code_numbers as f64 / coords.max(1) as f64;
            println!(
                "(voxels direct / learned: {} / {}; code numbers / 3N: {ratio:.2} %)",
                learned_voxels[0], learned_voxels[1]
            );
            learned_voxels = [0; 2];
            (code_numbers, coords) = (0, 0);
        }
        println!(
            "| {step} | {:.3} | {:.3} | {:.2} | {:.3e} | {:.3e} | {:.4} | {:.1} | {:.1} | {:.3} |",
            s.bpp / n,
            s.bpp_total / n,
            s.psnr / n,
            s.mse / n,
            s.chamfer / n,
            s.hausdorff / n,
            s.enc_ms / n,
            s.dec_ms / n,
            s.points_ratio / n
        );
    }
    Ok(())
}
