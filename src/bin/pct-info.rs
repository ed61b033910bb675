//! `pct-info`: what a `.pct` file holds, like `lasinfo`.

mod common;

use clap::Parser;
use pct::codec::Decoded;
use pct::container::{self, Container, ContainerError};
use pct::formats::Format;
use pct::{Budget, Limits};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "Examples:
  pct-info sweep.pct                 # what the file holds
  pct-info archive/*.pct             # one block per file
  pct-info --json a.pct b.pct | jq '.[].points'
With --json, stdout is one JSON array with an object per file (an object with \"error\" for a file
that cannot be read).
Exit status: 0 success; 1 a file could not be read; 2 bad usage.";

/// Print the header, sections, chunk index and model hash of .pct files.
#[derive(Parser)]
#[command(after_help = EXAMPLES)]
struct Args {
    /// The .pct files, or - for stdin (a single input).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Also list every chunk of the index.
    #[arg(long)]
    chunks: bool,
    /// Print JSON (an array with one object per file) instead of text.
    #[arg(long)]
    json: bool,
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
    let args: Args = common::parse_args("pct-info");
    if args.inputs.len() > 1 && args.inputs.iter().any(|i| i.as_os_str() == "-") {
        return common::usage("pct-info", "- (stdin) can only be the single input");
    }
    // Collected and written once, so that a closed pipe (`pct-info f | head`) is not an error.
    let mut out = String::new();
    let mut json = Vec::new();
    let mut failed = 0;
    for input in &args.inputs {
        let name = common::input_name(input);
        let result = common::read_input(input).and_then(|bytes| {
            let file = container::parse(&bytes, &Budget::new(Limits::default()))
                .map_err(|e: ContainerError| format!("{name}: {e}"))?;
            let decoded = pct::codec::decode(&bytes, &pct::codec::DecodeOptions::default())
                .map_err(|e| common::decode_error(&e, None));
            let report = Report { name: &name, size: bytes.len(), file: &file, decoded: decoded.as_ref() };
            if args.json {
                json.push(report.json(args.chunks));
            } else {
                if !out.is_empty() {
                    out.push('\n');
                }
                report.text(&mut out, args.chunks);
            }
            Ok(())
        });
        if let Err(e) = result {
            eprintln!("pct-info: error: {e}");
            json.push(Json::Obj(vec![("file", Json::Str(name)), ("error", Json::Str(e))]));
            failed += 1;
        }
    }
    if args.json {
        out = format!("{}\n", Json::Arr(json));
    }
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_all(out.as_bytes()).and_then(|_| stdout.flush()) {
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            return common::fail("pct-info", format!("stdout: {e}"));
        }
    }
    common::batch_result("pct-info", failed, args.inputs.len(), false)
}

/// One file, parsed and decoded (the voxel modes, classes, returns and colours are inside the
/// range-coded chunks).
struct Report<'a> {
    name: &'a str,
    size: usize,
    file: &'a Container<'a>,
    decoded: Result<&'a Decoded, &'a String>,
}

impl Report<'_> {
    fn cloud(&self) -> Option<&pct::PointCloud> {
        self.decoded.ok().map(|d| &d.cloud)
    }

    /// How many decoded points have each class, as lasinfo lists them.
    fn class_counts(&self) -> Vec<(u8, u64)> {
        let mut counts = [0u64; 256];
        self.cloud()
            .and_then(|c| c.classification.as_ref())
            .into_iter()
            .flatten()
            .for_each(|&c| counts[c as usize] += 1);
        (0..=255u8).zip(counts).filter(|&(_, k)| k > 0).collect()
    }

    /// How many decoded points are each return of how many: (number, of, count).
    fn return_counts(&self) -> Vec<(u8, u8, u64)> {
        let mut counts = [[0u64; 16]; 16];
        let returns = self.cloud().and_then(|c| c.returns.as_ref()).into_iter().flatten();
        returns.for_each(|r| counts[r[1] as usize & 15][r[0] as usize & 15] += 1);
        let mut v = Vec::new();
        for (of, row) in (0..16u8).zip(counts) {
            v.extend((0..16u8).zip(row).filter(|&(_, k)| k > 0).map(|(number, k)| (number, of, k)));
        }
        v
    }

    /// How many decoded points have each classification flag.
    fn flag_counts(&self) -> Option<Vec<(&'static str, u64)>> {
        let flags = self.cloud()?.flags.as_ref()?;
        let names = ["synthetic", "key point", "withheld", "overlap"];
        Some(
            (0..).zip(names).map(|(bit, n)| (n, flags.iter().filter(|&&f| f >> bit & 1 == 1).count() as u64)).collect(),
        )
    }

    /// The range of each colour channel, in the file's depth.
    fn colour_ranges(&self) -> Option<Vec<(&'static str, u16, u16)>> {
        let colour = self.cloud()?.colour.as_ref()?;
        let unit = if self.file.header.colour_bits == 8 { 257 } else { 1 };
        let range = |k: usize| {
            let values = || colour.iter().map(move |c| c[k] / unit);
            (values().min().unwrap_or(0), values().max().unwrap_or(0))
        };
        Some(["red", "green", "blue"].into_iter().enumerate().map(|(k, n)| (n, range(k).0, range(k).1)).collect())
    }

    fn refinement(&self) -> String {
        match self.file.refine {
            Some(pct::codec::scan::ring_filter::FILTER_RING_1)
                if self.file.header.is_scan() && self.file.header.version_minor >= container::SCAN_REFINEMENT_MINOR =>
            {
                "ring filter 1 (spec §10.5): points moved within their cells from their ring neighbours".to_string()
            }
            _ if self.file.header.is_scan() => "none (scan order has no cells: spec §8.10)".to_string(),
            _ if self.file.header.partition == container::PARTITION_RECORDS => {
                "none (the records layout codes each point's cell exactly: spec §8.12)".to_string()
            }
            None => "none (points at their cells' centres)".to_string(),
            Some(id) if pct::codec::refine::Filter::get(id).is_some() => format!("filter {id} (spec §10.1)"),
            Some(id) => format!("filter {id}, unknown to this build: ignored"),
        }
    }

    /// Each section tag with its count and bytes, the file header first.
    fn sections(&self) -> Vec<(String, u64, u64)> {
        let mut by_tag: Vec<(String, u64, u64)> = vec![("header".into(), 1, container::raw::FILE_HEADER_SIZE as u64)];
        for (tag, len) in &self.file.sections {
            // Tags are four ASCII letters in a valid file; others are shown as hex, not as text.
            let tag = if tag.iter().all(u8::is_ascii_alphanumeric) {
                String::from_utf8_lossy(tag).into_owned()
            } else {
                tag.iter().map(|b| format!("{b:02x}")).collect()
            };
            match by_tag.iter_mut().find(|t| t.0 == tag) {
                Some(t) => {
                    t.1 += 1;
                    t.2 += len;
                }
                None => by_tag.push((tag, 1, *len)),
            }
        }
        by_tag
    }

    fn source_format(&self) -> &'static str {
        Format::from_source_code(self.file.header.source_format).map_or("unknown", Format::name)
    }

    fn text(&self, out: &mut String, chunks: bool) {
        let (file, h) = (self.file, &self.file.header);
        let n = h.point_count.max(1) as f64;
        let _ = writeln!(out, "file:            {}", self.name);
        let _ = writeln!(out, "format:          .pct 1.{}", h.version_minor);
        let _ = writeln!(out, "size:            {} bytes, {:.3} bits/point", self.size, self.size as f64 * 8.0 / n);
        let _ = writeln!(out, "points:          {}", h.point_count);
        match self.decoded {
            _ if h.partition == container::PARTITION_SCAN => {
                let _ = writeln!(
                    out,
                    "partition:       scan order (§8.10): the points in the input's order, in spherical \
                     coordinates about the sensor"
                );
            }
            _ if h.partition == container::PARTITION_SCAN_SENSOR_ORDER => {
                let _ = writeln!(
                    out,
                    "partition:       scan order (§8.10.3): the points in their sensor's order (beam after beam, \
                     each by azimuth), not the input's, in spherical coordinates about the sensor"
                );
            }
            _ if h.partition == container::PARTITION_RECORDS => {
                let _ = writeln!(
                    out,
                    "partition:       records (§8.12): the points in the input's order, each predicted from \
                     the ones before it"
                );
            }
            Ok(d) => {
                let _ = writeln!(
                    out,
                    "voxels:          {} (direct: {}, learned: {})",
                    h.voxel_count, d.modes[0], d.modes[1]
                );
            }
            Err(e) => {
                let _ = writeln!(out, "voxels:          {} (modes unknown: {e})", h.voxel_count);
            }
        }
        let _ = writeln!(out, "chunks:          {}", h.chunk_count);
        let _ = writeln!(out, "source format:   {}", self.source_format());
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
            for (c, k) in self.class_counts() {
                let _ = writeln!(out, "  class {c:>3} {:<26} {k:>12}", class_name(c));
            }
        } else {
            let _ = writeln!(out, "classification:  no");
        }
        if h.has_returns() {
            let _ = writeln!(out, "returns:         yes, return number and number of returns (§8.7)");
            for (number, of, k) in self.return_counts() {
                let _ = writeln!(out, "  return {number:>2} of {of:>2} {k:>28}");
            }
        } else {
            let _ = writeln!(out, "returns:         no");
        }
        if h.has_flags() {
            let _ = writeln!(out, "class flags:     yes (§8.8)");
            for (name, k) in self.flag_counts().unwrap_or_default() {
                let _ = writeln!(out, "  {name:<20} {k:>27}");
            }
        } else {
            let _ = writeln!(out, "class flags:     no");
        }
        if h.has_colour() {
            let _ = writeln!(out, "colour:          yes, {} bits a channel (§8.9)", h.colour_bits);
            for (name, lo, hi) in self.colour_ranges().unwrap_or_default() {
                let _ = writeln!(out, "  {name:<20} {:>27}", format!("{lo}..={hi}"));
            }
        } else {
            let _ = writeln!(out, "colour:          no");
        }
        let _ = writeln!(out, "model hash:      {}", model_hash(&h.model_hash));
        let _ = writeln!(out, "refinement:      {}", self.refinement());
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
                let _ = writeln!(
                    out,
                    "  VLR {:<16} {:>6}  {} bytes  {}",
                    v.user_id,
                    v.record_id,
                    v.data.len(),
                    v.description
                );
            }
        }
        let _ = writeln!(out, "sections:");
        for (tag, count, len) in self.sections() {
            let _ = writeln!(out, "  {tag:<6} {count:>6} {len:>12}");
        }
        if chunks {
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
    }

    /// The same as [`Report::text`], as JSON: numbers as numbers, absent attributes as `null`.
    fn json(&self, chunks: bool) -> Json {
        let (file, h) = (self.file, &self.file.header);
        let num = |v: f64| Json::Num(v);
        let int = |v: u64| Json::Int(v);
        let triple = |v: [f64; 3]| Json::Arr(v.into_iter().map(Json::Num).collect());
        let present = |yes: bool, v: Json| if yes { v } else { Json::Null };
        let modes = match self.decoded {
            Ok(d) if h.partition == container::PARTITION_GRID => {
                Json::Obj(vec![("direct", int(d.modes[0])), ("learned", int(d.modes[1]))])
            }
            _ => Json::Null,
        };
        let classes = self.class_counts().into_iter().map(|(c, k)| {
            Json::Obj(vec![("class", int(c.into())), ("name", Json::Str(class_name(c).into())), ("points", int(k))])
        });
        let returns = self.return_counts().into_iter().map(|(number, of, k)| {
            Json::Obj(vec![("return", int(number.into())), ("of", int(of.into())), ("points", int(k))])
        });
        let flags = self.flag_counts().unwrap_or_default().into_iter().map(|(n, k)| (n, int(k))).collect();
        let colour = self
            .colour_ranges()
            .unwrap_or_default()
            .into_iter()
            .map(|(n, lo, hi)| (n, Json::Arr(vec![int(lo.into()), int(hi.into())])));
        let colour: Vec<(&str, Json)> = std::iter::once(("bits", int(h.colour_bits.into()))).chain(colour).collect();
        let las = file.las.as_ref().map_or(Json::Null, |las| {
            let vlrs = las.vlrs.iter().chain(&las.evlrs).map(|v| {
                Json::Obj(vec![
                    ("user_id", Json::Str(v.user_id.clone())),
                    ("record_id", int(v.record_id.into())),
                    ("bytes", int(v.data.len() as u64)),
                    ("description", Json::Str(v.description.clone())),
                ])
            });
            Json::Obj(vec![
                ("version", Json::Str(format!("{}.{}", las.version.0, las.version.1))),
                ("point_format", int(las.point_format.into())),
                ("scale", triple(las.scale)),
                ("offset", triple(las.offset)),
                ("vlrs", Json::Arr(vlrs.collect())),
            ])
        });
        let sections = self.sections().into_iter().map(|(tag, count, len)| {
            Json::Obj(vec![("tag", Json::Str(tag)), ("count", int(count)), ("bytes", int(len))])
        });
        let mut fields = vec![
            ("file", Json::Str(self.name.to_string())),
            ("format_version", Json::Str(format!("1.{}", h.version_minor))),
            ("bytes", int(self.size as u64)),
            ("bits_per_point", num(self.size as f64 * 8.0 / h.point_count.max(1) as f64)),
            ("points", int(h.point_count)),
            ("partition", Json::Str(partition_name(h.partition).into())),
            ("voxels", int(h.voxel_count)),
            ("voxel_modes", modes),
            ("decode_error", self.decoded.err().map_or(Json::Null, |e| Json::Str(e.clone()))),
            ("chunks", int(h.chunk_count.into())),
            ("source_format", Json::Str(self.source_format().into())),
            ("precision_m", num(h.step)),
            ("voxel_cells", Json::Arr(h.voxel_cells.iter().map(|&c| int(c.into())).collect())),
            ("origin", triple(h.origin)),
            ("bbox_min", triple(h.bbox_min)),
            ("bbox_max", triple(h.bbox_max)),
            (
                "intensity",
                present(
                    h.has_intensity(),
                    Json::Obj(vec![
                        ("min", num(h.intensity_min)),
                        ("step", num(h.intensity_step)),
                        ("by_cell", Json::Bool(h.intensity_by_cell())),
                    ]),
                ),
            ),
            ("classification", present(h.has_classification(), Json::Arr(classes.collect()))),
            ("returns", present(h.has_returns(), Json::Arr(returns.collect()))),
            ("class_flags", present(h.has_flags(), Json::Obj(flags))),
            ("colour", present(h.has_colour(), Json::Obj(colour))),
            ("model_hash", Json::Str(model_hash(&h.model_hash))),
            ("refinement", Json::Str(self.refinement())),
            ("las", las),
            ("sections", Json::Arr(sections.collect())),
        ];
        if chunks {
            let index = file.chunks.iter().map(|c| {
                let e = &c.entry;
                let (lo, hi) = pct::codec::region::chunk_box(h, e);
                Json::Obj(vec![
                    ("byte", int(e.section_offset)),
                    ("voxels", int(e.voxel_count.into())),
                    ("points", int(e.point_count.into())),
                    ("bytes", int(c.payload.len() as u64)),
                    ("min", triple(lo)),
                    ("max", triple(hi)),
                ])
            });
            fields.push(("chunk_index", Json::Arr(index.collect())));
        }
        Json::Obj(fields)
    }
}

/// Hex of a model hash; "none" when all zero.
fn model_hash(hash: &[u8; 32]) -> String {
    if hash.iter().all(|&b| b == 0) {
        "none".into()
    } else {
        pct::learned::hash_hex(hash)
    }
}

/// A JSON value, enough for this report.
enum Json {
    Null,
    Bool(bool),
    Int(u64),
    /// A non-finite number is written as `null`.
    Num(f64),
    Str(String),
    Arr(Vec<Json>),
    Obj(Vec<(&'static str, Json)>),
}

impl std::fmt::Display for Json {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let string = |f: &mut std::fmt::Formatter<'_>, s: &str| {
            f.write_str("\"")?;
            for c in s.chars() {
                match c {
                    '"' => f.write_str("\\\"")?,
                    '\\' => f.write_str("\\\\")?,
                    c if (c as u32) < 0x20 => write!(f, "\\u{:04x}", c as u32)?,
                    c => write!(f, "{c}")?,
                }
            }
            f.write_str("\"")
        };
        match self {
            Json::Null => f.write_str("null"),
            Json::Bool(b) => write!(f, "{b}"),
            Json::Int(v) => write!(f, "{v}"),
            Json::Num(v) if v.is_finite() => write!(f, "{v:?}"),
            Json::Num(_) => f.write_str("null"),
            Json::Str(s) => string(f, s),
            Json::Arr(items) => {
                f.write_str("[")?;
                for (i, item) in items.iter().enumerate() {
                    write!(f, "{}{item}", if i > 0 { "," } else { "" })?;
                }
                f.write_str("]")
            }
            Json::Obj(fields) => {
                f.write_str("{")?;
                for (i, (key, value)) in fields.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    string(f, key)?;
                    write!(f, ":{value}")?;
                }
                f.write_str("}")
            }
        }
    }
}

/// The `--json` name of a partition (spec §3 offset 36).
fn partition_name(partition: u8) -> &'static str {
    match partition {
        container::PARTITION_SCAN => "scan",
        container::PARTITION_RECORDS => "records",
        container::PARTITION_SCAN_SENSOR_ORDER => "scan_sensor_order",
        _ => "grid",
    }
}
