//! `pct-enc`: compress a point cloud (KITTI .bin, PLY, PCD, LAS, LAZ) into a `.pct` file.

mod common;

use clap::Parser;
use common::{Output, Progress};
use pct::codec::{encode, EncodeError, EncodeOptions};
use pct::formats::Format;
use pct::{formats, Budget, Limits, PointCloud};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const EXAMPLES: &str = "Examples:
  pct-enc sweep.bin -o sweep.pct                    # KITTI sweep at 1 cm
  pct-enc drive/*.bin -o archive/                   # many sweeps, archive/NAME.pct each
  pct-enc drive/*.bin                               # each beside its input, as NAME.pct
  pct-enc tile.laz -o tile.pct --precision 0.001    # HD-map tile at 1 mm, CRS kept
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
/// `number_of_returns`, `red`/`green`/`blue`; PCD `rgb`/`rgba`); of a LAS/LAZ point's other
/// attributes (GPS time, scan angle, ...) none is kept.
#[derive(Parser)]
#[command(after_help = EXAMPLES)]
struct Args {
    /// Input point clouds, or - for stdin (a single input).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output .pct file, or - for stdout, or a directory (an existing one, or a path ending in /)
    /// for several inputs. Without it, each input's file is written beside it as NAME.pct.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Input format (kitti, ply, pcd, las, laz); default: from the magic bytes, then the extension.
    #[arg(long, value_parser = |s: &str| common::parse_format(s, FORMATS))]
    format: Option<Format>,
    /// Quantisation step in metres (e.g. 0.001 to 0.5).
    #[arg(long, default_value = "0.01", value_parser = common::parse_precision, allow_hyphen_values = true)]
    precision: f64,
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
    /// Put every direct point back at its cell's centre: no refinement filter (spec §10.1) and no
    /// density table (§10.3), a file any 1.x reader decodes to the same points.
    #[arg(long)]
    no_refine: bool,
    /// The newest format version to write, for readers that know no newer one: 1.6 codes no
    /// file in scan order, 1.5 also drops the colours, 1.4 also the classification, returns and
    /// classification flags, 1.3 also codes intensities as 1.3 did (larger), 1.2 also writes no
    /// density table, 1.1 also no refinement filter. Default: 1.7 (the encoder still writes the
    /// oldest version that has what a file uses).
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

const FORMATS: &str = "kitti, ply, pcd, las, laz";

fn main() -> ExitCode {
    let args: Args = common::parse_args("pct-enc");
    // Every option and output path is checked before the first input is read.
    let (settings, outputs) = match Settings::new(&args)
        .and_then(|s| Ok((s, common::output_paths(&args.inputs, args.output.as_deref(), |_| "pct")?)))
    {
        Ok(v) => v,
        Err(e) => return common::usage("pct-enc", e),
    };
    // One input after another, each with every thread: a file's chunks are coded in parallel.
    let paths = &outputs.paths;
    let run = outputs
        .run("pct-enc", args.quiet, |i, progress| encode_one(&args, &settings, &args.inputs[i], &paths[i], progress));
    let (done, failed) = match run {
        Ok(r) => r,
        Err(status) => return status,
    };
    let mut total = Totals::default();
    done.iter().for_each(|t| total.add(t));
    if args.inputs.len() > 1 && !args.quiet && total.files > 0 {
        eprintln!(
            "{} files: {} points, {} bytes, {:.3} bits/point",
            total.files,
            total.points,
            total.bytes,
            total.bytes as f64 * 8.0 / total.points.max(1) as f64
        );
    }
    common::batch_result("pct-enc", failed, args.inputs.len(), true)
}

/// The options every input of a run shares, checked once before the first is read.
struct Settings {
    max_minor: u16,
    /// The encoder's options, but for each input's `source_format`.
    opts: EncodeOptions,
}

impl Settings {
    fn new(args: &Args) -> Result<Settings, String> {
        let newest = pct::container::raw::VERSION_MINOR;
        let max_minor = match args.max_version.as_deref() {
            None => newest,
            Some(v) => v
                .strip_prefix("1.")
                .and_then(|m| m.parse::<u16>().ok())
                .filter(|m| (1..=newest).contains(m))
                .ok_or_else(|| format!("--max-version {v}: expected 1.1 to 1.{newest}"))?,
        };
        let voxel_size = args
            .voxel_size
            .as_deref()
            .map(common::parse_triple)
            .transpose()
            .map_err(|e| format!("--voxel-size {e}"))?;
        // The learned transform only when asked for: with refinement filter 3 (the default) direct
        // coding is ahead of it at every step on KITTI val and Ouster (doc/learned.md). Without
        // refinement it still wins at coarse steps when duplicates are kept, so it is offered there.
        let code_len = args.code_len.or_else(|| {
            (!args.direct
                && !args.merge_duplicates
                && (args.no_refine || max_minor < 2)
                && args.precision >= pct::codec::LEARNED_DEFAULT_MIN_STEP)
                .then_some(pct::codec::LEARNED_DEFAULT_CODE_LEN)
        });
        let learned = match (&args.model, code_len) {
            (Some(path), _) => Some(common::load_model(path)?),
            (None, Some(l)) => Some(common::embedded_model(l)?),
            (None, None) => None,
        };
        let opts = EncodeOptions {
            step: args.precision,
            voxel_size,
            intensity: !args.no_intensity,
            threads: args.threads,
            learned,
            merge_duplicates: args.merge_duplicates,
            // Spec §3: rfin came with 1.2, dens with 1.3, intensities by cell with 1.4, classes,
            // returns and flags with 1.5, colour with 1.6, partition 1 (scan order) with 1.7.
            refine: (!args.no_refine && max_minor >= 2).then_some(pct::codec::DEFAULT_REFINE_FILTER),
            density: max_minor >= 3,
            intensity_by_cell: max_minor >= 4,
            classification: !args.no_classification && max_minor >= 5,
            returns: !args.no_returns && max_minor >= 5,
            flags: !args.no_flags && max_minor >= 5,
            colour: !args.no_colour && max_minor >= 6,
            scan: !args.no_scan && max_minor >= 7,
            ..EncodeOptions::default()
        };
        // The voxel in steps, checked as the encoder will, naming the option the user set.
        let max = pct::container::MAX_VOXEL_CELLS;
        for size in opts.voxel_metres() {
            let cells = (size / args.precision).round();
            if !(1.0..=f64::from(max)).contains(&cells) {
                return Err(match voxel_size {
                    Some(_) => format!(
                        "--voxel-size {size} m is {cells} steps of --precision {} m; it must be 1 to {max} steps",
                        args.precision
                    ),
                    None => format!(
                        "--precision {} m is coarser than the voxel ({size} m), which must be 1 to {max} steps; \
                         give a precision of at most {size} m, or a --voxel-size",
                        args.precision
                    ),
                });
            }
        }
        Ok(Settings { max_minor, opts })
    }
}

fn encode_one(
    args: &Args,
    settings: &Settings,
    input: &Path,
    out_path: &Path,
    progress: &Progress,
) -> Result<Totals, String> {
    let Settings { max_minor, ref opts } = *settings;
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
    if let Some(note) = attributes_note(args, opts, max_minor, &cloud) {
        say(note);
    }
    let opts = EncodeOptions { source_format: format.source_code(), ..opts.clone() };
    let pct = encode(&cloud, &opts).map_err(|e| format!("{name}: {}", encode_error(&e)))?;
    // What the file holds, read back from its header and index (spec §3).
    let file = pct::container::parse(&pct, &Budget::new(Limits::default())).map_err(|e| format!("{name}: {e}"))?;
    if let (true, Some(intensity)) = (opts.intensity, &cloud.intensity) {
        for note in intensity_notes(intensity, &file.header) {
            say(note);
        }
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

/// An encoding error, with the option to change where one helps.
fn encode_error(e: &EncodeError) -> String {
    match e {
        EncodeError::TooLarge { .. } => common::with_hint(e.to_string(), "raise --precision or --voxel-size"),
        _ => e.to_string(),
    }
}

/// The attributes of the input that the file does not keep, in one line; for LAS/LAZ input also
/// what is kept, every time: an archive that silently lost attributes would be found out too late.
fn attributes_note(args: &Args, opts: &EncodeOptions, max_minor: u16, cloud: &PointCloud) -> Option<String> {
    let older = format!("--max-version 1.{max_minor}");
    let reason = |flag: bool, name: &str| if flag { format!("--no-{name}") } else { older.clone() };
    let (classes, flags) = (reason(args.no_classification, "classification"), reason(args.no_flags, "flags"));
    let flagged = "classification flags";
    // (name in the LAS note, in the other, the input has it, the file keeps it, why not)
    let kinds = [
        ("intensity", "intensities", cloud.intensity.is_some(), opts.intensity, "--no-intensity".to_string()),
        ("classification", "classes", cloud.classification.is_some(), opts.classification, classes),
        ("returns", "returns", cloud.returns.is_some(), opts.returns, reason(args.no_returns, "returns")),
        (flagged, flagged, cloud.flags.is_some(), opts.flags, flags),
        ("colour", "colours", cloud.colour.is_some(), opts.colour, reason(args.no_colour, "colour")),
    ];
    let (mut kept, mut lost, mut plural, mut why) = (String::new(), String::new(), Vec::new(), Vec::new());
    for (what, what_plural, has, keeps, reason) in kinds {
        if has && keeps {
            kept.push_str(&format!("{what}, "));
        } else if has {
            lost.push_str(&format!("{what}, "));
            plural.push(what_plural);
            if !why.contains(&reason) {
                why.push(reason);
            }
        }
    }
    if cloud.las.is_some() {
        return Some(format!(
            "positions, {kept}the LAS header and its VLRs are kept; the points' other LAS attributes ({lost}GPS \
             time, scan angle, user data, point source, extra bytes) are not"
        ));
    }
    let (last, rest) = plural.split_last()?;
    let lost = if rest.is_empty() { last.to_string() } else { format!("{} and {last}", rest.join(", ")) };
    Some(format!("the points' {lost} are not kept ({})", why.join(", ")))
}

/// What the file's intensity quantiser (spec §8.4: `intensity_min`, `intensity_step`) does to the
/// input's intensities: non-finite ones, and values it does not keep exactly.
fn intensity_notes(intensity: &[f32], h: &pct::container::Header) -> Vec<String> {
    let mut notes = Vec::new();
    let (lo, step) = (h.intensity_min, h.intensity_step);
    // Spec §10: q = round((v - min) / step) clamped to 16 bits, decoded as f32(min + q * step);
    // a non-finite value is coded as q = 0.
    let decoded = |v: f32| {
        let q = if v.is_finite() { ((f64::from(v) - lo) / step).round().clamp(0.0, 65535.0) } else { 0.0 };
        (lo + q * step) as f32
    };
    let non_finite = intensity.iter().filter(|v| !v.is_finite()).count();
    if non_finite > 0 {
        notes.push(format!("{non_finite} intensities are NaN or infinite: they are coded as {}", decoded(f32::NAN)));
    }
    let finite = || intensity.iter().copied().filter(|v| v.is_finite());
    let max_error = finite().map(|v| (f64::from(v) - f64::from(decoded(v))).abs()).fold(0.0, f64::max);
    if max_error > 0.0 {
        let distinct = |values: &mut Vec<u32>| {
            values.sort_unstable();
            values.dedup();
            values.len()
        };
        let before = distinct(&mut finite().map(f32::to_bits).collect());
        let after = distinct(&mut finite().map(|v| decoded(v).to_bits()).collect());
        let hi = finite().fold(f32::NEG_INFINITY, f32::max);
        notes.push(format!(
            "intensities are not kept exactly: their range {lo}..{hi} is coded in 65535 steps of {step:.3e}, so \
             {before} distinct values become {after}, each within {max_error:.2e} (an outlier widens the range)"
        ));
    }
    notes
}

/// How many voxels each mode took, read back by decoding the file's chunks (their modes are inside
/// the range-coded payloads; `--quiet` skips this decoding).
fn mode_counts(pct: &[u8], opts: &EncodeOptions, h: &pct::container::Header) -> Result<String, String> {
    if h.partition == pct::container::PARTITION_SCAN {
        return Ok("coded in scan order (spec §8.10), which costs less here than voxels: no voxel went to the \
                   learned transform"
            .into());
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
