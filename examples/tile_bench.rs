//! Speed of map tiles through PCT against LAZ (issue 21's speed bar, issue 19's "Map tiles"):
//! interleaved runs, medians.
//!
//! - Library: PCT encode (the tile's `PointCloud`, default options at the tile's own scale, to
//!   .pct bytes) and decode (back to a `PointCloud`), all threads, against the `laz` crate's
//!   `compress_buffer` / `decompress_buffer` of the same point records (one thread) and its
//!   `par_compress_buffer` / `par_decompress` (rayon, all threads).
//! - Whole process: `pct-enc TILE.laz`, `pct-dec X.pct -o Y.laz` and `-o Y.las`, against this
//!   program reading the LAZ with the `las` crate (`--las-read`) and reading it and writing it
//!   again as LAZ (`--las-copy`), each a process of its own. With `--baseline DIR`, that build's
//!   `pct-enc` / `pct-dec` in the same rounds.
//!
//! cargo build --release -p pct --bins --example tile_bench
//! target/release/examples/tile_bench ../shared/data/las/train/bcts_1.laz [...] [--runs 5] [--baseline DIR]
//!     [--threads N] [--library]
//!
//! `--threads N`: PCT's library encode and decode on N threads (0, the default: all cores);
//! `--library`: the library rows only (a profile's driver: `perf record` of it).

use pct::formats::{read, Format};
use pct::{Budget, Limits};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Seconds `f` takes.
fn timed<R>(f: impl FnOnce() -> Result<R>) -> Result<(f64, R)> {
    let t = Instant::now();
    let r = f()?;
    Ok((t.elapsed().as_secs_f64(), r))
}

/// Seconds a process takes; an error names it where it fails.
fn process(program: &Path, args: &[&str]) -> Result<f64> {
    let t = Instant::now();
    let out = Command::new(program).args(args).output()?;
    let s = t.elapsed().as_secs_f64();
    if !out.status.success() {
        return Err(format!("{} {args:?}: {}", program.display(), String::from_utf8_lossy(&out.stderr)).into());
    }
    Ok(s)
}

/// The `laz` crate's items of point format `pf` with `extra` extra bytes.
fn laz_vlr(pf: u8, extra: u16) -> Result<laz::LazVlr> {
    Ok(laz::LazVlr::from_laz_items(laz::LazItemRecordBuilder::default_for_point_format_id(pf, extra)?))
}

/// `laz::par_decompress_buffer`, whose slice of the points leaves out the last chunk's last
/// eight bytes in laz 0.13 and gives the last of its fixed-size chunks the full size (and
/// panics): the same with both corrected.
fn par_decompress(data: &[u8], out: &mut [u8], vlr: &laz::LazVlr) -> Result<()> {
    let mut table: Vec<laz::laszip::ChunkTableEntry> =
        laz::laszip::ChunkTable::read_from(Cursor::new(data), vlr)?.as_ref().to_vec();
    // A table of fixed-size chunks gives the last one the full size too: it holds the rest.
    let record = vlr.items_size();
    let before: u64 = table.iter().rev().skip(1).map(|e| e.point_count).sum();
    if let Some(last) = table.last_mut() {
        last.point_count = (out.len() as u64 / record).checked_sub(before).ok_or("more chunks than points")?;
    }
    let points: usize = table.iter().map(|e| e.byte_count as usize).sum();
    let at = std::mem::size_of::<i64>();
    let points = data.get(at..at + points).ok_or("a chunk table past the end of the LAZ")?;
    Ok(laz::par_decompress(points, out, vlr, &table)?)
}

/// `--las-read TILE`: the `las` crate reads every point; `--las-copy TILE OUT`: and writes them to OUT.
fn las_process(args: &[String]) -> Result<bool> {
    let (mode, tile) = match args {
        [m, t, ..] if m == "--las-read" || m == "--las-copy" => (m.as_str(), t),
        _ => return Ok(false),
    };
    let mut reader = las::Reader::from_path(tile)?;
    let points = reader.read_all()?;
    if mode == "--las-copy" {
        // Compressed: the output's name ends in .laz.
        let out = args.get(2).ok_or("--las-copy TILE OUT")?;
        let mut writer = las::Writer::from_path(out, reader.header().clone())?;
        writer.write_points(&points)?;
        writer.close()?;
    }
    Ok(true)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if las_process(&args)? {
        return Ok(());
    }
    let (mut tiles, mut runs, mut baseline) = (Vec::new(), 5usize, None);
    let (mut threads, mut library_only) = (0usize, false);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--runs" => runs = it.next().ok_or("--runs N")?.parse()?,
            "--baseline" => baseline = Some(PathBuf::from(it.next().ok_or("--baseline DIR")?)),
            "--threads" => threads = it.next().ok_or("--threads N")?.parse()?,
            "--library" => library_only = true,
            _ => tiles.push(a.clone()),
        }
    }
    let me = std::env::current_exe()?;
    let bins = me.parent().and_then(Path::parent).ok_or("no target dir")?.to_path_buf();
    let scratch = tempfile::tempdir()?;
    let at = |name: &str| scratch.path().join(name).to_string_lossy().into_owned();
    println!("| tile | points | what | PCT s | PCT Mpt/s | peer | peer s | peer Mpt/s | PCT / peer |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for tile in &tiles {
        let bytes = std::fs::read(tile)?;
        let cloud = read(&bytes, Format::Laz, &Budget::new(Limits::default()))?;
        let n = cloud.len();
        let meta = cloud.las.as_ref().ok_or("no LAS metadata")?;
        let fields = cloud.las_fields.as_ref().ok_or("no LAS fields")?;
        let (pf, extra) = (fields.point_format, fields.extra_len as u16);
        let mut reader = las::Reader::new(Cursor::new(bytes.clone()))?;
        let records = reader.read_points(n as u64)?.raw_bytes().to_vec();
        let opts = pct::codec::EncodeOptions {
            step: meta.finest_scale(),
            las_fields: true,
            source_format: Format::Laz.source_code(),
            threads,
            ..Default::default()
        };
        let decode_opts = pct::codec::DecodeOptions { threads, ..Default::default() };
        let mut t: [Vec<f64>; 6] = Default::default();
        for _ in 0..runs {
            let (s, file) = timed(|| Ok(pct::codec::encode(&cloud, &opts)?))?;
            t[0].push(s);
            let (s, laz_bytes) = timed(|| {
                let mut out = Cursor::new(Vec::new());
                laz::compress_buffer(&mut out, &records, laz_vlr(pf, extra)?)?;
                Ok(out.into_inner())
            })?;
            t[1].push(s);
            let (s, par_bytes) = timed(|| {
                let mut out = Cursor::new(Vec::new());
                laz::par_compress_buffer(&mut out, &records, &laz_vlr(pf, extra)?)?;
                Ok(out.into_inner())
            })?;
            t[2].push(s);
            let (s, back) = timed(|| Ok(pct::codec::decode(&file, &decode_opts)?))?;
            t[3].push(s);
            if back.cloud.len() != n || back.cloud.las_fields.as_ref() != Some(fields) {
                return Err(format!("{tile}: the decoded tile differs from the source").into());
            }
            let mut plain = vec![0u8; records.len()];
            t[4].push(timed(|| Ok(laz::decompress_buffer(&laz_bytes, &mut plain, laz_vlr(pf, extra)?)?))?.0);
            let mut par = vec![0u8; records.len()];
            t[5].push(timed(|| par_decompress(&par_bytes, &mut par, &laz_vlr(pf, extra)?))?.0);
            if plain != records || par != records {
                return Err(format!("{tile}: laz does not give the records back").into());
            }
        }
        let name = Path::new(tile).file_name().map_or(tile.clone(), |f| f.to_string_lossy().into_owned());
        let mpts = |s: f64| n as f64 / s / 1e6;
        let row = |what: &str, ours: &mut Vec<f64>, peer: &str, theirs: &mut Vec<f64>| {
            let (a, b) = (median(ours), median(theirs));
            println!(
                "| {name} | {n} | {what} | {a:.3} | {:.2} | {peer} | {b:.3} | {:.2} | {:.2} |",
                mpts(a),
                mpts(b),
                a / b
            );
        };
        let [enc, laz_c, laz_pc, dec, laz_d, laz_pd] = &mut t;
        row("encode (library)", &mut enc.clone(), "laz compress_buffer", laz_c);
        row("encode (library)", enc, "laz par_compress_buffer", laz_pc);
        row("decode (library)", &mut dec.clone(), "laz decompress_buffer", laz_d);
        row("decode (library)", dec, "laz par_decompress", laz_pd);
        if library_only {
            continue;
        }
        // Whole processes, interleaved: PCT (and the baseline's), then the las crate.
        let mut programs: Vec<(&str, PathBuf)> = vec![("PCT", bins.clone())];
        if let Some(b) = &baseline {
            programs.push(("baseline", b.clone()));
        }
        let mut p: Vec<[Vec<f64>; 3]> = vec![Default::default(); programs.len()];
        let (mut las_read, mut las_copy) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            for (k, (_, dir)) in programs.iter().enumerate() {
                let (pct, laz_out, las_out) = (at("x.pct"), at("y.laz"), at("y.las"));
                p[k][0].push(process(&dir.join("pct-enc"), &[tile, "-o", &pct, "-f"])?);
                p[k][1].push(process(&dir.join("pct-dec"), &[&pct, "-o", &laz_out, "-f"])?);
                p[k][2].push(process(&dir.join("pct-dec"), &[&pct, "-o", &las_out, "-f"])?);
            }
            las_read.push(process(&me, &["--las-read", tile])?);
            las_copy.push(process(&me, &["--las-copy", tile, &at("copy.laz")])?);
        }
        for (k, (label, _)) in programs.iter().enumerate() {
            let [e, dl, ds] = &mut p[k];
            row(&format!("{label} pct-enc TILE.laz"), e, "las read (process)", &mut las_read.clone());
            row(&format!("{label} pct-dec -o .laz"), dl, "las read + write LAZ (process)", &mut las_copy.clone());
            row(&format!("{label} pct-dec -o .las"), ds, "las read (process)", &mut las_read.clone());
        }
    }
    Ok(())
}
