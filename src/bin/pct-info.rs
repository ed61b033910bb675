//! `pct-info`: what a `.pct` file holds, like `lasinfo`.

use clap::Parser;
use pct::cli;
use pct::container::{self, ContainerError};
use pct::{Budget, Limits};
use std::path::PathBuf;
use std::process::ExitCode;

/// Print the header, sections, chunk index and model hash of a .pct file.
///
/// Example: pct-info sweep.pct
#[derive(Parser)]
#[command(version)]
struct Args {
    /// The .pct file, or - for stdin.
    input: PathBuf,
    /// Also list every chunk of the index.
    #[arg(long)]
    chunks: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => cli::fail("pct-info", e),
    }
}

fn run(args: &Args) -> Result<(), String> {
    let bytes = cli::read_input(&args.input)?;
    let name = cli::input_name(&args.input);
    let file = container::parse(&bytes, &Budget::new(Limits::default()))
        .map_err(|e: ContainerError| format!("{name}: {e}"))?;
    let h = &file.header;
    let n = h.point_count.max(1) as f64;
    println!("file:            {name}");
    println!("format:          .pct 1.{}", h.version_minor);
    println!("size:            {} bytes, {:.3} bits/point", bytes.len(), bytes.len() as f64 * 8.0 / n);
    println!("points:          {}", h.point_count);
    println!("voxels:          {} (direct: {})", h.voxel_count, h.voxel_count);
    println!("chunks:          {}", h.chunk_count);
    println!("source format:   {}", cli::source_format_name(h.source_format));
    println!("precision:       {} m", h.step);
    let vs = h.voxel_cells.map(|c| c as f64 * h.step);
    println!(
        "voxel size:      {} x {} x {} m ({} x {} x {} steps)",
        vs[0], vs[1], vs[2], h.voxel_cells[0], h.voxel_cells[1], h.voxel_cells[2]
    );
    println!("origin:          {:.3} {:.3} {:.3}", h.origin[0], h.origin[1], h.origin[2]);
    println!("bbox min:        {:.3} {:.3} {:.3}", h.bbox_min[0], h.bbox_min[1], h.bbox_min[2]);
    println!("bbox max:        {:.3} {:.3} {:.3}", h.bbox_max[0], h.bbox_max[1], h.bbox_max[2]);
    if h.has_intensity() {
        println!("intensity:       yes, min {} step {}", h.intensity_min, h.intensity_step);
    } else {
        println!("intensity:       no");
    }
    println!("model hash:      {}", cli::hash_hex(&h.model_hash));
    if let Some(las) = &file.las {
        println!(
            "LAS source:      LAS {}.{}, point format {}, scale {:?}, offset {:?}, {} VLRs, {} EVLRs",
            las.version.0,
            las.version.1,
            las.point_format,
            las.scale,
            las.offset,
            las.vlrs.len(),
            las.evlrs.len()
        );
        for v in las.vlrs.iter().chain(&las.evlrs) {
            println!("  VLR {:<16} {:>6}  {} bytes  {}", v.user_id, v.record_id, v.data.len(), v.description);
        }
    }
    println!("sections:");
    let mut by_tag: Vec<([u8; 4], u64, u64)> = Vec::new();
    for (tag, len) in &file.sections {
        match by_tag.iter_mut().find(|t| t.0 == *tag) {
            Some(t) => {
                t.1 += 1;
                t.2 += len;
            }
            None => by_tag.push((*tag, 1, *len)),
        }
    }
    println!("  {:<6} {:>6} {:>12}", "header", 1, container::raw::FILE_HEADER_SIZE);
    for (tag, count, len) in by_tag {
        println!("  {:<6} {:>6} {:>12}", String::from_utf8_lossy(&tag), count, len);
    }
    if args.chunks {
        println!("chunk index:");
        for (i, c) in file.chunks.iter().enumerate() {
            let e = &c.entry;
            println!(
                "  {i:>4}  byte {:>10}  {:>6} voxels {:>8} points  voxels {:?}..={:?}  {} bytes",
                e.section_offset,
                e.voxel_count,
                e.point_count,
                e.voxel_min,
                e.voxel_max,
                c.payload.len()
            );
        }
    }
    Ok(())
}
