//! `pct-info`: what a `.pct` file holds, like `lasinfo`.

use clap::Parser;
use pct::cli;
use pct::container::{self, ContainerError};
use pct::{Budget, Limits};
use std::fmt::Write as _;
use std::io::Write as _;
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

/// The ASPRS name of a LAS class (LAS 1.4 R15, table 17).
fn class_name(c: u8) -> &'static str {
    const NAMES: [&str; 19] = [
        "never classified",
        "unclassified",
        "ground",
        "low vegetation",
        "medium vegetation",
        "high vegetation",
        "building",
        "low point (noise)",
        "model key point / reserved",
        "water",
        "rail",
        "road surface",
        "overlap / reserved",
        "wire guard (shield)",
        "wire conductor (phase)",
        "transmission tower",
        "wire-structure connector",
        "bridge deck",
        "high noise",
    ];
    match c {
        0..=18 => NAMES[c as usize],
        19..=63 => "reserved",
        _ => "user definable",
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => cli::fail("pct-info", e),
    }
}

fn run(args: &Args) -> Result<(), String> {
    // Collected and written once, so that a closed pipe (`pct-info f | head`) is not an error.
    let mut out = String::new();
    let bytes = cli::read_input(&args.input)?;
    let name = cli::input_name(&args.input);
    let file = container::parse(&bytes, &Budget::new(Limits::default()))
        .map_err(|e: ContainerError| format!("{name}: {e}"))?;
    let h = &file.header;
    let n = h.point_count.max(1) as f64;
    let _ = writeln!(out, "file:            {name}");
    let _ = writeln!(out, "format:          .pct 1.{}", h.version_minor);
    let _ = writeln!(out, "size:            {} bytes, {:.3} bits/point", bytes.len(), bytes.len() as f64 * 8.0 / n);
    let _ = writeln!(out, "points:          {}", h.point_count);
    // The mode of each voxel is inside the range-coded chunks: decode them to count.
    let decoded = pct::codec::decode(&bytes, &pct::codec::DecodeOptions::default());
    match &decoded {
        _ if h.partition == container::PARTITION_SCAN => {
            let _ = writeln!(
                out,
                "partition:       scan order (§8.10): the points in their sensor's order, in spherical coordinates \
                 about the sensor"
            );
        }
        Ok(d) => {
            let _ =
                writeln!(out, "voxels:          {} (direct: {}, learned: {})", h.voxel_count, d.modes[0], d.modes[1]);
        }
        Err(e) => {
            let _ = writeln!(out, "voxels:          {} (modes unknown: {e})", h.voxel_count);
        }
    }
    let _ = writeln!(out, "chunks:          {}", h.chunk_count);
    let _ = writeln!(out, "source format:   {}", cli::source_format_name(h.source_format));
    let _ = writeln!(out, "precision:       {} m", h.step);
    let vs = h.voxel_cells.map(|c| c as f64 * h.step);
    let _ = writeln!(
        out,
        "voxel size:      {} x {} x {} m ({} x {} x {} steps)",
        vs[0], vs[1], vs[2], h.voxel_cells[0], h.voxel_cells[1], h.voxel_cells[2]
    );
    let _ = writeln!(out, "origin:          {:.3} {:.3} {:.3}", h.origin[0], h.origin[1], h.origin[2]);
    let _ = writeln!(out, "bbox min:        {:.3} {:.3} {:.3}", h.bbox_min[0], h.bbox_min[1], h.bbox_min[2]);
    let _ = writeln!(out, "bbox max:        {:.3} {:.3} {:.3}", h.bbox_max[0], h.bbox_max[1], h.bbox_max[2]);
    if h.has_intensity() {
        let by_cell = if h.intensity_by_cell() { ", by cell (§8.4)" } else { "" };
        let _ = writeln!(out, "intensity:       yes, min {} step {}{by_cell}", h.intensity_min, h.intensity_step);
    } else {
        let _ = writeln!(out, "intensity:       no");
    }
    if h.has_classification() {
        let _ = writeln!(out, "classification:  yes (§8.6)");
        // How many decoded points have each class, as lasinfo lists them.
        if let Some(classes) = decoded.as_ref().ok().and_then(|d| d.cloud.classification.as_ref()) {
            let mut counts = [0u64; 256];
            classes.iter().for_each(|&c| counts[c as usize] += 1);
            for (c, &k) in counts.iter().enumerate().filter(|(_, &k)| k > 0) {
                let _ = writeln!(out, "  class {c:>3} {:<26} {k:>12}", class_name(c as u8));
            }
        }
    } else {
        let _ = writeln!(out, "classification:  no");
    }
    if h.has_returns() {
        let _ = writeln!(out, "returns:         yes, return number and number of returns (§8.7)");
        // How many decoded points are each return of how many, as lasinfo lists them.
        if let Some(returns) = decoded.as_ref().ok().and_then(|d| d.cloud.returns.as_ref()) {
            let mut counts = [[0u64; 16]; 16];
            returns.iter().for_each(|r| counts[r[1] as usize & 15][r[0] as usize & 15] += 1);
            for (of, row) in counts.iter().enumerate() {
                for (number, &k) in row.iter().enumerate().filter(|(_, &k)| k > 0) {
                    let _ = writeln!(out, "  return {number:>2} of {of:>2} {k:>28}");
                }
            }
        }
    } else {
        let _ = writeln!(out, "returns:         no");
    }
    if h.has_flags() {
        let _ = writeln!(out, "class flags:     yes (§8.8)");
        if let Some(flags) = decoded.as_ref().ok().and_then(|d| d.cloud.flags.as_ref()) {
            for (bit, name) in ["synthetic", "key point", "withheld", "overlap"].into_iter().enumerate() {
                let k = flags.iter().filter(|&&f| f >> bit & 1 == 1).count();
                let _ = writeln!(out, "  {name:<20} {k:>27}");
            }
        }
    } else {
        let _ = writeln!(out, "class flags:     no");
    }
    if h.has_colour() {
        let _ = writeln!(out, "colour:          yes, {} bits a channel (§8.9)", h.colour_bits);
        if let Some(colour) = decoded.as_ref().ok().and_then(|d| d.cloud.colour.as_ref()) {
            // The range of each channel, in the file's depth.
            let unit = if h.colour_bits == 8 { 257 } else { 1 };
            for (k, name) in ["red", "green", "blue"].into_iter().enumerate() {
                let lo = colour.iter().map(|c| c[k] / unit).min().unwrap_or(0);
                let hi = colour.iter().map(|c| c[k] / unit).max().unwrap_or(0);
                let _ = writeln!(out, "  {name:<20} {:>27}", format!("{lo}..={hi}"));
            }
        }
    } else {
        let _ = writeln!(out, "colour:          no");
    }
    let _ = writeln!(out, "model hash:      {}", cli::hash_hex(&h.model_hash));
    let refinement = match file.refine {
        _ if h.partition == container::PARTITION_SCAN => "none (scan order has no cells: spec §8.10)".to_string(),
        None => "none (points at their cells' centres)".to_string(),
        Some(id) if pct::codec::refine::Filter::get(id).is_some() => format!("filter {id} (spec §10.1)"),
        Some(id) => format!("filter {id}, unknown to this build: ignored"),
    };
    let _ = writeln!(out, "refinement:      {refinement}");
    if let Some(d) = &file.density {
        let (lo, hi) = d.counts.iter().fold((u8::MAX, 0), |(lo, hi), &c| (lo.min(c), hi.max(c)));
        let _ = writeln!(
            out,
            "density:         {} range bins around {:.3} {:.3} {:.3}, {lo} to {hi} points a cell (spec §10.3)",
            d.counts.len(),
            d.centre[0],
            d.centre[1],
            d.centre[2]
        );
    }
    if let Some(q) = h.learned_quant {
        let _ = writeln!(
            out,
            "learned quant:   centre {} m, log-scale {}, quaternion {}, code {}",
            q.centre_step(h.step),
            q.log_scale_step(),
            q.quat_step(),
            q.code_step()
        );
    }
    if let Some(las) = &file.las {
        let _ = writeln!(
            out,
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
            let _ =
                writeln!(out, "  VLR {:<16} {:>6}  {} bytes  {}", v.user_id, v.record_id, v.data.len(), v.description);
        }
    }
    let _ = writeln!(out, "sections:");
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
    let _ = writeln!(out, "  {:<6} {:>6} {:>12}", "header", 1, container::raw::FILE_HEADER_SIZE);
    for (tag, count, len) in by_tag {
        let _ = writeln!(out, "  {:<6} {:>6} {:>12}", String::from_utf8_lossy(&tag), count, len);
    }
    if args.chunks {
        let _ = writeln!(out, "chunk index:");
        for (i, c) in file.chunks.iter().enumerate() {
            let e = &c.entry;
            let (lo, hi) = pct::codec::region::chunk_box(h, e);
            let _ = writeln!(
                out,
                "  {i:>4}  byte {:>10}  {:>6} voxels {:>8} points  voxels {:?}..={:?}  {} bytes  \
                 x {:.3}..{:.3} y {:.3}..{:.3} z {:.3}..{:.3}",
                e.section_offset,
                e.voxel_count,
                e.point_count,
                e.voxel_min,
                e.voxel_max,
                c.payload.len(),
                lo[0],
                hi[0],
                lo[1],
                hi[1],
                lo[2],
                hi[2]
            );
        }
    }
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(out.as_bytes()).and_then(|_| stdout.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(format!("stdout: {e}")),
        _ => Ok(()),
    }
}
