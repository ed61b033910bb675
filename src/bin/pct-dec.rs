//! `pct-dec`: decompress a `.pct` file to PLY, KITTI .bin, PCD, LAS or LAZ.

mod common;

use clap::Parser;
use common::{Output, Progress};
use pct::codec::region::Region;
use pct::codec::{decode, DecodeOptions};
use pct::formats::{self, Format, PlyEncoding, WriteOptions};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const EXAMPLES: &str = "Examples:
  pct-dec sweep.pct -o sweep.ply           # binary little-endian PLY
  pct-dec sweep.pct -o sweep.ply --ascii   # ASCII PLY
  pct-dec tile.pct -o tile.laz             # LAZ with the source's header and CRS
  pct-dec sweep.pct -o - --format bin      # KITTI .bin to stdout
  pct-dec archive/*.pct -o out/ --format ply   # many files, out/NAME.ply each
  pct-dec archive/*.pct                    # each beside its input, in its source format
  pct-dec tile.pct -o part.laz --region 885100,629800,885150,629850
                                           # the points of a 50 x 50 m square only
One line per file on stderr (and a total for several); notes say what the output format cannot hold.
Exit status: 0 success; 1 an input could not be read, decoded or written; 2 bad usage.";

/// Decompress a .pct file to a point cloud.
#[derive(Parser)]
#[command(after_help = EXAMPLES, mut_args = common::Files::help(INPUTS_HELP, OUTPUT_HELP))]
struct Args {
    #[command(flatten)]
    files: common::Files,
    /// Output format (ply, kitti, pcd, las, laz); default: from the output's extension (PLY for
    /// stdout), or, for outputs named after their inputs, the format each file was made from.
    #[arg(long, value_parser = |s: &str| common::parse_format(s, "ply, kitti, pcd, las, laz"))]
    format: Option<Format>,
    /// Write ASCII PLY instead of binary.
    #[arg(long)]
    ascii: bool,
    /// Overwrite the output if it exists.
    #[arg(short, long)]
    force: bool,
    /// Model file (.pctm) for files made with a model this build does not embed.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Ignore the file's refinement filter (spec §10.1), density table (§10.3) and ring filter
    /// (§10.5): the coded points at their cells' centres, as a 1.1 decoder gives them (faster, each
    /// coordinate within step / 2 of its cell's centre).
    #[arg(long)]
    no_refine: bool,
    /// Decode only the points in a box of the file's coordinates, bounds included:
    /// XMIN,YMIN,XMAX,YMAX (any z) or XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX. Only the chunks that can hold
    /// such points are decoded (spec §6.1); the points are those a whole decoding has there.
    #[arg(long, allow_hyphen_values = true)]
    region: Option<String>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Write float32 coordinates (KITTI .bin, PCD) without the warning when they move the points
    /// by more than a tenth of the file's precision (georeferenced tiles: centimetres).
    #[arg(long)]
    force_float32: bool,
    /// Print nothing on success (errors and warnings still go to stderr).
    #[arg(short, long)]
    quiet: bool,
}

const INPUTS_HELP: &str = "Input .pct files, or - for stdin (a single input)";
const OUTPUT_HELP: &str = "Output file (.ply, .bin, .pcd, .las, .laz), or - for stdout, or a directory (an existing one, or a path ending in /) for several inputs. Without it, each input's cloud is written beside it as NAME.EXT";

fn main() -> ExitCode {
    // Every option and output path is checked before the first input is read.
    let (args, settings) = match common::parse_checked("pct-dec", Settings::new) {
        Ok(v) => v,
        Err(status) => return status,
    };
    // An output named after its input takes --format, else the format its file was made from
    // (header `source_format`, spec §3), as gunzip gives back what was compressed.
    let named_formats: Vec<Format> =
        args.files.inputs.iter().map(|i| args.format.unwrap_or_else(|| common::decode::source_format(i))).collect();
    let outputs = match args.files.output_paths(|i| named_formats[i].extension()) {
        Ok(o) => o,
        Err(e) => return common::usage("pct-dec", e),
    };
    let formats: Vec<Format> = match outputs
        .paths
        .iter()
        .zip(&named_formats)
        .map(|(output, &named)| match args.format {
            Some(f) => Ok(f),
            None if outputs.named => Ok(named),
            None if output.as_os_str() == "-" => Ok(Format::Ply),
            None => Format::from_extension(output).ok_or_else(|| {
                format!("-o {}: cannot tell the output format from the extension; pass --format", output.display())
            }),
        })
        .collect()
    {
        Ok(f) => f,
        Err(e) => return common::usage("pct-dec", e),
    };
    let paths = &outputs.paths;
    let run = outputs.run("pct-dec", args.quiet, |i, progress| {
        decode_one(&args, &settings, &args.files.inputs[i], &paths[i], formats[i], progress)
    });
    let (done, failed) = match run {
        Ok(r) => r,
        Err(status) => return status,
    };
    let total = done.iter().fold([0u64; 3], |t, [points, bytes]| [t[0] + 1, t[1] + points, t[2] + bytes]);
    if args.files.inputs.len() > 1 && !args.quiet && total[0] > 0 {
        eprintln!("{} files: {} points, {} bytes written", total[0], total[1], total[2]);
    }
    common::batch_result("pct-dec", failed, args.files.inputs.len(), true)
}

/// The options every input shares, checked once before the first is read.
struct Settings {
    region: Option<Region>,
    model: Option<std::sync::Arc<pct::learned::Model>>,
}

impl Settings {
    fn new(args: &Args) -> Result<Settings, String> {
        let region = args.region.as_deref().map(Region::parse).transpose().map_err(|e| format!("--region: {e}"))?;
        let model = args.model.as_deref().map(common::load_model).transpose()?;
        Ok(Settings { region, model })
    }
}

/// Decodes one input; returns the points and bytes written.
fn decode_one(
    args: &Args,
    settings: &Settings,
    input: &Path,
    out_path: &Path,
    format: Format,
    progress: &Progress,
) -> Result<[u64; 2], String> {
    let output = Output::create(out_path, input, args.force)?;
    let bytes = common::read_input(input)?;
    let name = common::input_name(input);
    if let Some(h) = common::read_input_header(input) {
        progress.start(&name, usize::try_from(h.point_count).unwrap_or(usize::MAX));
    }
    let options = DecodeOptions {
        threads: args.threads,
        model: settings.model.clone(),
        skip_refinement: args.no_refine,
        region: settings.region,
        ..Default::default()
    };
    let mut decoded =
        decode(&bytes, &options).map_err(|e| format!("{name}: {}", common::decode_error(&e, args.model.as_deref())))?;
    let say = |kind: &str, msg: String| {
        if kind == "warning" || !args.quiet {
            progress.say(format_args!("pct-dec: {kind}: {name}: {msg}"));
        }
    };
    if settings.region.is_some() {
        say("note", common::decode::region_note(&decoded));
    }
    for (kind, note) in common::decode::losses(&mut decoded, format, args.force_float32) {
        say(kind, note);
    }
    let opts = WriteOptions { ply: if args.ascii { PlyEncoding::Ascii } else { PlyEncoding::BinaryLittleEndian } };
    let out_name = common::output_name(out_path);
    let written = match output {
        Output::Stdout => {
            let bytes = write_to_memory(&decoded.cloud, format, opts).map_err(|e| format!("{out_name}: {e}"))?;
            Output::Stdout.write_all(&bytes, out_path)?;
            bytes.len() as u64
        }
        Output::File(file) => {
            let handle = file.handle().map_err(|e| e.to_string())?;
            formats::write(&decoded.cloud, format, opts, handle).map_err(|e| format!("{out_name}: {e}"))?;
            file.commit().map_err(|e| e.to_string())?;
            std::fs::metadata(out_path).map_or(0, |m| m.len())
        }
    };
    let points = decoded.cloud.len() as u64;
    if !args.quiet {
        progress.say(format_args!("{name} -> {out_name}: {points} points ({}), {written} bytes", format.name()));
    }
    Ok([points, written])
}

/// Writes into memory (for stdout). The LAS writer wants to own a `'static` seekable sink, so it
/// gets a shared cursor whose bytes are taken back after it is done.
fn write_to_memory(
    cloud: &pct::PointCloud,
    format: Format,
    opts: WriteOptions,
) -> Result<Vec<u8>, formats::FormatError> {
    let shared = std::sync::Arc::new(std::sync::Mutex::new(Cursor::new(Vec::new())));
    formats::write(cloud, format, opts, SharedCursor(shared.clone()))?;
    let bytes = shared.lock().map(|mut c| std::mem::take(c.get_mut())).unwrap_or_default();
    Ok(bytes)
}

/// A `Cursor<Vec<u8>>` behind a shared handle, so the bytes can be recovered after a writer that
/// requires `'static` ownership is dropped.
#[derive(Debug)]
struct SharedCursor(std::sync::Arc<std::sync::Mutex<Cursor<Vec<u8>>>>);

impl std::io::Write for SharedCursor {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().map_err(|_| std::io::Error::other("poisoned"))?.write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Seek for SharedCursor {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.0.lock().map_err(|_| std::io::Error::other("poisoned"))?.seek(pos)
    }
}
