//! `pct-enc`: compress a point cloud (KITTI .bin, PLY, PCD, LAS, LAZ) into a `.pct` file.

use clap::Parser;
use pct::cli::{self, Output};
use pct::codec::{encode, EncodeOptions};
use pct::{formats, Budget, Limits};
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
Non-finite coordinates (NaN, inf) are dropped and counted on stderr; --strict rejects the file instead.";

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
#[command(version, after_help = EXAMPLES)]
struct Args {
    /// Input point clouds, or - for stdin (a single input).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output .pct file, or - for stdout, or a directory (an existing one, or a path ending in /)
    /// for several inputs. Without it, each input's file is written beside it as NAME.pct.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Input format (kitti, ply, pcd, las, laz); default: from the magic bytes, then the extension.
    #[arg(long)]
    format: Option<String>,
    /// Quantisation step in metres (e.g. 0.001 to 0.5).
    #[arg(long, default_value_t = 0.01)]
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
    /// Print nothing on success.
    #[arg(short, long)]
    quiet: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (settings, outputs) = match Settings::new(&args)
        .and_then(|s| Ok((s, cli::output_paths(&args.inputs, args.output.as_deref(), |_| "pct")?.paths)))
    {
        Ok(v) => v,
        Err(e) => return cli::fail("pct-enc", e),
    };
    // One input after another, each with every thread: a file's chunks are coded in parallel.
    // A failed input is reported and the others still go ahead, as gzip does.
    let (mut failed, mut total) = (0, Totals::default());
    for (input, output) in args.inputs.iter().zip(&outputs) {
        match encode_one(&args, &settings, input, output) {
            Ok(t) => total.add(&t),
            Err(e) => {
                eprintln!("pct-enc: error: {e}");
                failed += 1;
            }
        }
    }
    if args.inputs.len() > 1 && !args.quiet && total.files > 0 {
        eprintln!(
            "{} files: {} points, {} bytes, {:.3} bits/point",
            total.files,
            total.points,
            total.bytes,
            total.bytes as f64 * 8.0 / total.points.max(1) as f64
        );
    }
    cli::batch_result("pct-enc", failed, args.inputs.len())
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

/// The options every input of a run shares, checked once before the first is read.
struct Settings {
    max_minor: u16,
    voxel_size: Option<[f64; 3]>,
    learned: Option<std::sync::Arc<pct::learned::Model>>,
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
        let voxel_size =
            args.voxel_size.as_deref().map(cli::parse_triple).transpose().map_err(|e| format!("--voxel-size {e}"))?;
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
            (Some(path), _) => Some(cli::load_model(path)?),
            (None, Some(l)) => {
                let shipped: Vec<usize> = pct::learned::embedded_models().iter().map(|m| m.code_len).collect();
                let m = pct::learned::embedded_for_code_len(l).ok_or_else(|| {
                    format!("--code-len {l}: no embedded model of that code length (shipped: {shipped:?})")
                })?;
                Some(std::sync::Arc::new(m.load().map_err(|e| format!("embedded model {}: {e}", m.name))?))
            }
            (None, None) => None,
        };
        Ok(Settings { max_minor, voxel_size, learned })
    }
}

fn encode_one(args: &Args, settings: &Settings, input: &Path, out_path: &Path) -> Result<Totals, String> {
    let Settings { max_minor, voxel_size, ref learned } = *settings;
    let output = Output::create(out_path, input, args.force)?;
    let bytes = cli::read_input(input)?;
    let format = cli::input_format(input, &bytes, args.format.as_deref())?;
    let name = cli::input_name(input);
    let mut cloud =
        formats::read(&bytes, format, &Budget::new(Limits::default())).map_err(|e| format!("{name}: {e}"))?;
    let bad = cloud.count_non_finite();
    if bad > 0 {
        if args.strict {
            return Err(format!("{name}: {bad} points have non-finite coordinates (--strict)"));
        }
        cloud.drop_non_finite();
        eprintln!("pct-enc: warning: {name}: dropped {bad} points with non-finite coordinates");
    }
    let keeps_classes = !args.no_classification && max_minor >= 5;
    let keeps_returns = !args.no_returns && max_minor >= 5;
    let keeps_flags = !args.no_flags && max_minor >= 5;
    let keeps_colour = !args.no_colour && max_minor >= 6;
    let coloured = cloud.colour.is_some();
    if !args.quiet && cloud.las.is_some() {
        // Said every time: an archive that silently lost attributes would be found out too late.
        let (mut kept, mut lost) = (String::new(), String::new());
        let kinds = [
            (keeps_classes, "classification, "),
            (keeps_returns, "returns, "),
            (keeps_flags, "classification flags, "),
        ];
        for (keeps, what) in kinds {
            if keeps { &mut kept } else { &mut lost }.push_str(what);
        }
        if coloured {
            if keeps_colour { &mut kept } else { &mut lost }.push_str("colour, ");
        }
        eprintln!(
            "pct-enc: note: {name}: positions, intensity, {kept}the LAS header and its VLRs are kept; the \
             points' other LAS attributes ({lost}GPS time, scan angle, user data, point source, extra bytes) \
             are not"
        );
    } else if !args.quiet {
        let classes = max_minor < 5 && (cloud.classification.is_some() || cloud.returns.is_some());
        let dropped = match (classes, max_minor < 6 && coloured) {
            (true, true) => "classes, returns and colours",
            (true, false) => "classes and returns",
            (false, true) => "colours",
            (false, false) => "",
        };
        if !dropped.is_empty() {
            eprintln!("pct-enc: note: {name}: the points' {dropped} are not kept (--max-version 1.{max_minor})");
        }
    }
    let opts = EncodeOptions {
        step: args.precision,
        voxel_size,
        intensity: !args.no_intensity,
        threads: args.threads,
        source_format: cli::source_format_code(format),
        learned: learned.clone(),
        merge_duplicates: args.merge_duplicates,
        // Spec §3: rfin came with 1.2, dens with 1.3, intensities by cell with 1.4.
        refine: (!args.no_refine && max_minor >= 2).then_some(pct::codec::DEFAULT_REFINE_FILTER),
        density: max_minor >= 3,
        intensity_by_cell: max_minor >= 4,
        classification: keeps_classes,
        returns: keeps_returns,
        flags: keeps_flags,
        colour: keeps_colour,
        // Spec §3: partition 1 came with 1.7.
        scan: !args.no_scan && max_minor >= 7,
        ..EncodeOptions::default()
    };
    let pct = encode(&cloud, &opts).map_err(|e| format!("{name}: {e}"))?;
    output.write_all(&pct, out_path)?;
    if !args.quiet && out_path.as_os_str() != "-" {
        let n = cloud.len().max(1) as f64;
        // The header's point count: fewer than the input's when merging, though a density table
        // (spec §10.3) gives the decoded cloud about the input's count back.
        let file = pct::container::parse(&pct, &pct::Budget::new(pct::Limits::default())).ok();
        let kept = file.as_ref().map_or(0, |f| f.header.point_count);
        let merged = match file.as_ref().map(|f| f.density.is_some()) {
            _ if kept == cloud.len() as u64 => String::new(),
            Some(true) => {
                format!(", {kept} coded after merging duplicates; the density table decodes about the input's count")
            }
            _ => format!(", {kept} kept after merging duplicates"),
        };
        eprintln!(
            "{} -> {}: {} points ({}{merged}), {} bytes, {:.3} bits/point",
            name,
            out_path.display(),
            cloud.len(),
            format.name(),
            pct.len(),
            pct.len() as f64 * 8.0 / n
        );
    }
    Ok(Totals { files: 1, points: cloud.len() as u64, bytes: pct.len() as u64 })
}
