//! `pct-dec`: decompress a `.pct` file to PLY, KITTI .bin, PCD, LAS or LAZ.

use clap::Parser;
use pct::cli::{self, Output};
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
                                           # the points of a 50 x 50 m square only";

/// Decompress a .pct file to a point cloud.
#[derive(Parser)]
#[command(version, after_help = EXAMPLES)]
struct Args {
    /// Input .pct files, or - for stdin (a single input).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output file (.ply, .bin, .pcd, .las, .laz), or - for stdout, or a directory (an existing
    /// one, or a path ending in /) for several inputs. Without it, each input's cloud is written
    /// beside it as NAME.EXT.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Output format (ply, kitti, pcd, las, laz); default: from the output's extension (PLY for
    /// stdout), or, for outputs named after their inputs, the format each file was made from.
    #[arg(long)]
    format: Option<String>,
    /// Write ASCII PLY instead of binary.
    #[arg(long)]
    ascii: bool,
    /// Overwrite the output if it exists.
    #[arg(short, long)]
    force: bool,
    /// Model file (.pctm) for files made with a model this build does not embed.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Ignore the file's refinement filter (spec §10.1) and density table (§10.3): the coded points
    /// at their cells' centres, as a 1.1 decoder gives them (faster, each coordinate within
    /// step / 2 of its cell's centre).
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
}

fn main() -> ExitCode {
    let args = Args::parse();
    let forced = match args
        .format
        .as_deref()
        .map(|f| Format::parse(f).ok_or_else(|| format!("unknown --format {f:?} (ply, kitti, pcd, las, laz)")))
    {
        None => None,
        Some(Ok(f)) => Some(f),
        Some(Err(e)) => return cli::fail("pct-dec", e),
    };
    // An output named after its input takes --format, else the format its file was made from
    // (header `source_format`, spec §3), as gunzip gives back what was compressed.
    let named_formats: Vec<Format> = args.inputs.iter().map(|i| forced.unwrap_or_else(|| source_format(i))).collect();
    let outputs = match cli::output_paths(&args.inputs, args.output.as_deref(), |i| extension(named_formats[i])) {
        Ok(o) => o,
        Err(e) => return cli::fail("pct-dec", e),
    };
    let cli::Outputs { paths: outputs, named } = outputs;
    let mut failed = 0;
    for (i, (input, output)) in args.inputs.iter().zip(&outputs).enumerate() {
        let format = match forced {
            Some(f) => Ok(f),
            None if named => Ok(named_formats[i]),
            None if output.as_os_str() == "-" => Ok(Format::Ply),
            None => Format::from_extension(output).ok_or_else(|| {
                format!("{}: cannot tell the output format from the extension; pass --format", output.display())
            }),
        };
        if let Err(e) = format.and_then(|f| decode_one(&args, input, output, f)) {
            eprintln!("pct-dec: error: {e}");
            failed += 1;
        }
    }
    cli::batch_result("pct-dec", failed, args.inputs.len())
}

/// The format a `.pct` file was made from, for naming its output; PLY when the header does not
/// say or cannot be read (the decoding then reports why).
fn source_format(input: &Path) -> Format {
    let header = cli::read_input_header(input);
    match header.map(|h| h.source_format) {
        Some(1) => Format::Kitti,
        Some(3) => Format::Pcd,
        Some(4) => Format::Las,
        Some(5) => Format::Laz,
        _ => Format::Ply,
    }
}

fn extension(f: Format) -> &'static str {
    match f {
        Format::Kitti => "bin",
        Format::Ply => "ply",
        Format::Pcd => "pcd",
        Format::Las => "las",
        Format::Laz => "laz",
    }
}

fn decode_one(args: &Args, input: &Path, out_path: &Path, format: Format) -> Result<(), String> {
    let region = args.region.as_deref().map(Region::parse).transpose().map_err(|e| format!("--region: {e}"))?;
    let output = Output::create(out_path, input, args.force)?;
    let bytes = cli::read_input(input)?;
    let name = cli::input_name(input);
    let model = args.model.as_deref().map(cli::load_model).transpose()?;
    let decoded = decode(
        &bytes,
        &DecodeOptions { threads: args.threads, model, skip_refinement: args.no_refine, region, ..Default::default() },
    )
    .map_err(|e| format!("{name}: {e}"))?;
    if region.is_some() {
        eprintln!(
            "pct-dec: {name}: {} points lie in the region ({} of the file's {} chunks decoded)",
            decoded.cloud.len(),
            decoded.chunks_decoded,
            decoded.header.chunk_count
        );
    }
    let opts = WriteOptions { ply: if args.ascii { PlyEncoding::Ascii } else { PlyEncoding::BinaryLittleEndian } };
    let out_name = cli::output_name(out_path);
    let c = &decoded.cloud;
    if (c.classification.is_some() || c.returns.is_some()) && matches!(format, Format::Kitti | Format::Pcd) {
        eprintln!(
            "pct-dec: note: {name}: {} has no classification or returns fields, so the points' classes and \
             returns are not written (write .ply, .las or .laz to keep them)",
            format.name()
        );
    }
    if c.flags.as_ref().is_some_and(|f| f.iter().any(|&f| f != 0)) && format != Format::Las && format != Format::Laz {
        eprintln!(
            "pct-dec: note: {name}: {} has no classification flags field, so the synthetic, key point, withheld \
             and overlap flags are not written (write .las or .laz to keep them)",
            format.name()
        );
    }
    if let Some(colour) = &c.colour {
        if format == Format::Kitti {
            eprintln!("pct-dec: note: {name}: KITTI .bin has no colour field, so the points' colours are not written");
        } else if format == Format::Pcd && formats::EightBit::of(colour) == formats::EightBit::HighByte {
            eprintln!(
                "pct-dec: note: {name}: PCD's rgb holds 8 bits a channel, so the 16-bit colours are written as \
                 their high bytes (write .ply, .las or .laz to keep them)"
            );
        }
    }
    match output {
        Output::Stdout => {
            let bytes = write_to_memory(&decoded.cloud, format, opts).map_err(|e| format!("{out_name}: {e}"))?;
            Output::Stdout.write_all(&bytes, out_path)
        }
        Output::File(file) => {
            let handle = file.handle().map_err(|e| e.to_string())?;
            formats::write(&decoded.cloud, format, opts, handle).map_err(|e| format!("{out_name}: {e}"))?;
            file.commit().map_err(|e| e.to_string())
        }
    }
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
