//! `pct-enc`: compress a point cloud (KITTI .bin, PLY, PCD, LAS, LAZ) into a `.pct` file.

mod common;

use clap::Parser;
use common::encode::{EncodeChoices, Settings};
use common::{Output, Progress};
use pct::codec::{encode, EncodeOptions};
use pct::formats::Format;
use pct::{formats, Budget, Limits};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const EXAMPLES: &str = "Examples:
  pct-enc sweep.bin -o sweep.pct                    # KITTI sweep at 1 cm
  pct-enc drive/*.bin -o archive/                   # many sweeps, archive/NAME.pct each
  pct-enc drive/*.bin                               # each beside its input, as NAME.pct
  pct-enc tile.laz -o tile.pct                      # HD-map tile at its own scale: every field exact
  cat scan.ply | pct-enc - -o - > scan.pct          # stdin to stdout
  pct-enc sweep.bin -o sweep.pct --precision 0.2    # coarse, every point kept, refined
  pct-enc sweep.bin -o sweep.pct --precision 0.2 --merge-duplicates   # smallest for its D1
  pct-enc sweep.bin -o sweep.pct --precision 0.2 --code-len 9   # voxels offered to the learned transform
Non-finite coordinates (NaN, inf) are dropped and counted on stderr; --strict rejects the file instead.
Every attribute or precision the file does not keep is said on stderr (a note per input).
Exit status: 0 success; 1 an input could not be read, coded or written; 2 bad usage.";

/// Compress a point cloud into a .pct file.
///
/// Every point is kept (with --merge-duplicates, one per occupied grid cell, and a density table
/// that gives the decoded cloud about the input's count back). Direct voxels round each coordinate
/// to a grid of --precision metres and are refined where that helps (spec §10.1). With --code-len
/// or --model, voxels are also offered to a learned transform and coded that way where it costs
/// less. Intensity/reflectance, classification, LAS returns, classification flags and colour are
/// kept when the input has them (LAS/LAZ; PLY `classification`, `return_number`,
/// `number_of_returns`, `red`/`green`/`blue`; PCD `rgb`/`rgba`). A LAS/LAZ tile keeps every other
/// point field too (GPS time, scan angle, point source id, user data, scan flags, NIR, wave packets,
/// extra bytes), its header and VLRs, and without --precision is coded at its own scale: exact.
#[derive(Parser)]
#[command(after_help = EXAMPLES, mut_args = common::Files::help(INPUTS_HELP, OUTPUT_HELP))]
struct Args {
    #[command(flatten)]
    files: common::Files,
    /// Input format (kitti, ply, pcd, las, laz); default: from the magic bytes, then the extension.
    #[arg(long, value_parser = |s: &str| common::parse_format(s, FORMATS))]
    format: Option<Format>,
    /// Quantisation step in metres (e.g. 0.001 to 0.5); default 0.01, and for LAS/LAZ input the
    /// tile's own scale (exact).
    #[arg(long, value_parser = common::parse_precision, allow_hyphen_values = true)]
    precision: Option<f64>,
    /// Code every voxel in direct mode, even where the learned transform would cost less.
    #[arg(long, conflicts_with_all = ["code_len", "model"])]
    direct: bool,
    /// Voxel size in metres: one value or x,y,z [default: with the learned transform 2,2,10, or
    /// 1,1,10 (the models' voxel) with --no-refine; else 8,8,40].
    #[arg(long)]
    voxel_size: Option<String>,
    /// Code one point per occupied cell (mean position and intensity, most frequent class, returns
    /// and flags), as G-PCC does: far fewer bits at coarse precisions. With refinement, a density
    /// table (spec §10.3) lets the decoder give each cell about as many points as it merged,
    /// spread over its surface.
    #[arg(long)]
    merge_duplicates: bool,
    /// Put every direct point back at its cell's centre: no refinement filter (spec §10.1), no
    /// density table (§10.3) and no ring filter (§10.5), a file any 1.x reader decodes to the same
    /// points.
    #[arg(long)]
    no_refine: bool,
    /// The newest format version to write, for readers that know no newer one: 1.9 codes no
    /// scan-order cells (a sweep on its own grid is then not lossless), 1.8 no beam layout, 1.7
    /// no LAS fields, 1.6 no file in scan order, 1.5 also drops the colours, 1.4 also the
    /// classification, returns and classification flags, 1.3 also codes intensities as 1.3 did
    /// (larger), 1.2 also writes no density table, 1.1 also no refinement filter. Default: the
    /// newest (the encoder still writes the oldest version that has what a file uses).
    #[arg(long, value_name = "1.N")]
    max_version: Option<String>,
    /// Drop intensity/reflectance even if the input has it.
    #[arg(long)]
    no_intensity: bool,
    /// Drop the classification even if the input has it.
    #[arg(long)]
    no_classification: bool,
    /// Drop the LAS return numbers and numbers of returns even if the input has them.
    #[arg(long)]
    no_returns: bool,
    /// Drop the LAS classification flags (synthetic, key point, withheld, overlap) even if the
    /// input has them.
    #[arg(long)]
    no_flags: bool,
    /// Drop the colours (red, green, blue) even if the input has them.
    #[arg(long)]
    no_colour: bool,
    /// Never code in scan order (spec §8.10), only in the voxel grid: chunks then cover compact
    /// boxes (for region queries) and points come back in spatial order. By default a cloud that
    /// carries at most an intensity is also coded in its own order, in spherical coordinates
    /// about the sensor (which the encoder finds), and that file is kept when it costs less
    /// in rate-distortion terms (fewer bits for about the same error).
    #[arg(long)]
    no_scan: bool,
    /// Decode in the input's order: the decoded file lists the points as the input did. A sweep
    /// that scan order can code is coded so with its points in the order they came (spec §8.10),
    /// even where the grid or the sensor's order (beam after beam, spec §8.10.3) would be smaller;
    /// any other input takes the records layout (spec §8.12), larger than the voxel grid's, with
    /// no learned transform and no refinement. A LAS/LAZ input at its own scale takes the records
    /// layout by default (its records then come back exact and in order).
    #[arg(long, conflicts_with = "merge_duplicates")]
    keep_order: bool,
    /// Turn off every part whose weights were fitted on training data: the refinement filters
    /// (spec §10.1; with them the density table, §10.3), scan order's ring filter (§10.5), the
    /// direct mode's trained initial contexts (§8.3.8) and the learned transform, so that what
    /// they gain can be measured.
    #[arg(long, conflicts_with_all = ["code_len", "model"])]
    no_learned: bool,
    /// Reject input with non-finite coordinates instead of dropping those points.
    #[arg(long)]
    strict: bool,
    /// Overwrite the output if it exists.
    #[arg(short, long)]
    force: bool,
    /// Worker threads (0 = all cores); the output does not depend on it.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Use the learned transform with the embedded model of this code length (9, 18, 36 or 72), at
    /// any precision: each voxel is coded learned or direct, whichever costs less.
    #[arg(long)]
    code_len: Option<usize>,
    /// Use the learned transform with this model file (.pctm) instead of an embedded one.
    #[arg(long, conflicts_with = "code_len")]
    model: Option<PathBuf>,
    /// Print nothing on success (errors and warnings still go to stderr).
    #[arg(short, long)]
    quiet: bool,
}

const INPUTS_HELP: &str = "Input point clouds, or - for stdin (a single input)";
const OUTPUT_HELP: &str = "Output .pct file, or - for stdout, or a directory (an existing one, or a path ending in /) for several inputs. Without it, each input's file is written beside it as NAME.pct";

const FORMATS: &str = "kitti, ply, pcd, las, laz";

fn main() -> ExitCode {
    // Every option and output path is checked before the first input is read.
    let checked =
        common::parse_checked("pct-enc", |args: &Args| Ok((settings(args)?, args.files.output_paths(|_| "pct")?)));
    let (args, (settings, outputs)) = match checked {
        Ok(v) => v,
        Err(status) => return status,
    };
    // One input after another, each with every thread: a file's chunks are coded in parallel.
    let paths = &outputs.paths;
    let run = outputs.run("pct-enc", args.quiet, |i, progress| {
        encode_one(&args, &settings, &args.files.inputs[i], &paths[i], progress)
    });
    let (done, failed) = match run {
        Ok(r) => r,
        Err(status) => return status,
    };
    let mut total = Totals::default();
    done.iter().for_each(|t| total.add(t));
    if args.files.inputs.len() > 1 && !args.quiet && total.files > 0 {
        eprintln!(
            "{} files: {} points, {} bytes, {:.3} bits/point",
            total.files,
            total.points,
            total.bytes,
            total.bytes as f64 * 8.0 / total.points.max(1) as f64
        );
    }
    common::batch_result("pct-enc", failed, args.files.inputs.len(), true)
}

/// The encoder's choices of `args`, `--voxel-size` parsed; the version is checked first.
fn settings(args: &Args) -> Result<Settings, String> {
    let max_minor = common::encode::max_minor(args.max_version.as_deref())?;
    let voxel_size =
        args.voxel_size.as_deref().map(common::parse_triple).transpose().map_err(|e| format!("--voxel-size {e}"))?;
    let choices = EncodeChoices {
        precision: args.precision.unwrap_or(pct::codec::EncodeOptions::default().step),
        precision_from_las_scale: args.precision.is_none(),
        direct: args.direct,
        voxel_size,
        merge_duplicates: args.merge_duplicates,
        no_refine: args.no_refine,
        no_intensity: args.no_intensity,
        no_classification: args.no_classification,
        no_returns: args.no_returns,
        no_flags: args.no_flags,
        no_colour: args.no_colour,
        no_scan: args.no_scan,
        keep_order: args.keep_order,
        no_learned: args.no_learned,
        threads: args.threads,
        code_len: args.code_len,
        model: args.model.clone(),
    };
    Settings::new(&choices, max_minor).map_err(String::from)
}

fn encode_one(
    args: &Args,
    settings: &Settings,
    input: &Path,
    out_path: &Path,
    progress: &Progress,
) -> Result<Totals, String> {
    let output = Output::create(out_path, input, args.force)?;
    let bytes = common::read_input(input)?;
    let format = common::input_format(input, &bytes, args.format)?;
    let name = common::input_name(input);
    let mut cloud =
        formats::read(&bytes, format, &Budget::new(Limits::default())).map_err(|e| format!("{name}: {e}"))?;
    if cloud.is_empty() {
        return Err(format!("{name}: empty input: 0 points ({} bytes of {})", bytes.len(), format.name()));
    }
    progress.start(&name, cloud.len());
    let say = |msg: String| {
        if !args.quiet {
            progress.say(format_args!("pct-enc: note: {name}: {msg}"));
        }
    };
    let bad = cloud.count_non_finite();
    if bad > 0 {
        if args.strict {
            return Err(format!("{name}: {bad} points have non-finite coordinates (--strict)"));
        }
        cloud.drop_non_finite();
        progress.say(format_args!("pct-enc: warning: {name}: dropped {bad} points with non-finite coordinates"));
        if cloud.is_empty() {
            return Err(format!("{name}: empty input: 0 points with finite coordinates"));
        }
    }
    if let Some(note) = settings.attributes_note(&cloud) {
        say(note);
    }
    let (opts, scale_note) = settings.options_for(&cloud, format.source_code());
    if let Some(note) = scale_note {
        say(note);
    }
    let pct = encode(&cloud, &opts).map_err(|e| format!("{name}: {}", common::encode::encode_error(&e)))?;
    // What the file holds, read back from its header and index (spec §3).
    let file = pct::container::parse(&pct, &Budget::new(Limits::default())).map_err(|e| format!("{name}: {e}"))?;
    if let (true, Some(intensity)) = (opts.intensity, &cloud.intensity) {
        for note in common::encode::intensity_notes(intensity, &file.header) {
            say(note);
        }
    }
    if let Some(note) = common::encode::order_note(&file.header) {
        say(note);
    }
    if opts.learned.is_some() && !args.quiet {
        say(mode_counts(&pct, &opts, &file.header)?);
    }
    output.write_all(&pct, out_path)?;
    if !args.quiet && out_path.as_os_str() != "-" {
        let n = cloud.len() as f64;
        // The header's point count: fewer than the input's when merging, though a density table
        // (spec §10.3) gives the decoded cloud about the input's count back.
        let kept = file.header.point_count;
        let merged = match file.density.is_some() {
            _ if kept == cloud.len() as u64 => String::new(),
            true => {
                format!(", {kept} coded after merging duplicates; the density table decodes about the input's count")
            }
            false => format!(", {kept} kept after merging duplicates"),
        };
        progress.say(format_args!(
            "{} -> {}: {} points ({}{merged}), {} bytes, {:.3} bits/point",
            name,
            out_path.display(),
            cloud.len(),
            format.name(),
            pct.len(),
            pct.len() as f64 * 8.0 / n
        ));
    }
    Ok(Totals { files: 1, points: cloud.len() as u64, bytes: pct.len() as u64 })
}

/// How many voxels each mode took, read back by decoding the file's chunks (their modes are inside
/// the range-coded payloads; `--quiet` skips this decoding).
fn mode_counts(pct: &[u8], opts: &EncodeOptions, h: &pct::container::Header) -> Result<String, String> {
    if h.is_scan() {
        return Ok("coded in scan order (spec §8.10), which costs less here than voxels: no voxel went to the \
                   learned transform"
            .into());
    }
    if h.partition == pct::container::PARTITION_RECORDS {
        return Ok("coded in the records layout (spec §8.12): every point in the input's order, no voxels".into());
    }
    let options = pct::codec::DecodeOptions {
        threads: opts.threads,
        model: opts.learned.clone(),
        skip_refinement: true,
        ..Default::default()
    };
    let d = pct::codec::decode(pct, &options).map_err(|e| format!("reading back the voxel modes: {e}"))?;
    let [direct, learned] = d.modes;
    Ok(format!("voxels by mode: {direct} direct, {learned} learned (of {})", direct + learned))
}

/// What one input added to a run.
#[derive(Default)]
struct Totals {
    files: usize,
    points: u64,
    bytes: u64,
}

impl Totals {
    fn add(&mut self, t: &Totals) {
        self.files += t.files;
        self.points += t.points;
        self.bytes += t.bytes;
    }
}
