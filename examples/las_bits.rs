//! Where a LAS tile's bits go: per field, PCT's LAS-field models (src/codec/las_fields.rs) in the
//! tile's source order, in the codec's chunk order, and in each chunk's acquisition order (with
//! the bits of that order as a path, src/codec/las_order.rs), against LAZ (the `laz` crate) of the same
//! records, whose share of each field is measured as what LAZ saves when that field is zeroed in
//! every record. Also times the field coder against the `laz` crate's compress and decompress of
//! the whole records (one thread each; on a loaded machine, a rough comparison).
//!
//! cargo run --release --example las_bits -- ../shared/data/las/train/bcts_1.laz [...]

use pct::codec::las_fields::{cost, decode, encode, extra_widths, FIELD_NAMES};
use pct::codec::{direct::Shape, morton, DIRECT_VOXEL_SIZE};
use pct::entropy::{Decoder, Encoder};
use pct::formats::{read, Format};
use pct::{Budget, Limits};
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::time::Instant;

/// Bytes of LAZ of `records` (of `point_format` with `extra` extra bytes).
fn laz_len(records: &[u8], point_format: u8, extra: u16) -> Result<usize, Box<dyn std::error::Error>> {
    let items = laz::LazItemRecordBuilder::default_for_point_format_id(point_format, extra)?;
    let vlr = laz::LazVlr::from_laz_items(items);
    let mut out = Cursor::new(Vec::new());
    laz::compress_buffer(&mut out, records, vlr)?;
    Ok(out.into_inner().len())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for path in std::env::args().skip(1) {
        let bytes = std::fs::read(&path)?;
        let cloud = read(&bytes, Format::Laz, &Budget::new(Limits::default()))?;
        let fields = cloud.las_fields.as_ref().ok_or("no LAS fields")?;
        let meta = cloud.las.as_ref().ok_or("no LAS metadata")?;
        let n = cloud.len();
        let widths = extra_widths(&meta.vlrs, fields.extra_len);
        let pf = fields.point_format;
        let mut reader = las::Reader::new(Cursor::new(bytes.clone()))?;
        let points = reader.read_points(n as u64)?;
        let records = points.raw_bytes().to_vec();
        let len = points.record_len();
        let extended = pf >= 6;
        let laz_full = laz_len(&records, pf, fields.extra_len as u16)?;
        println!(
            "{path}: {n} points, LAS {}.{} point format {pf}, {} extra bytes, file {} bytes",
            meta.version.0,
            meta.version.1,
            fields.extra_len,
            bytes.len()
        );
        println!("  LAZ of the records: {laz_full} bytes, {:.2} bits/point", laz_full as f64 * 8.0 / n as f64);
        // LAZ's share of each field: what zeroing it saves. Byte ranges (and a mask) of each field.
        let gps_at = if extended { 22 } else { 20 };
        let base = [20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67][usize::from(pf)];
        let mut parts: Vec<(&str, Vec<(usize, u8)>)> = vec![
            ("point source id", if extended { vec![(20, 0xff), (21, 0xff)] } else { vec![(18, 0xff), (19, 0xff)] }),
            ("scan flags", if extended { vec![(15, 0xf0)] } else { vec![(14, 0xc0)] }),
            ("scan angle", if extended { vec![(18, 0xff), (19, 0xff)] } else { vec![(16, 0xff)] }),
            ("user data", vec![(17, 0xff)]),
        ];
        if pf != 0 && pf != 2 {
            parts.push(("GPS time", (gps_at..gps_at + 8).map(|k| (k, 0xff)).collect()));
        }
        if pf == 8 || pf == 10 {
            parts.push(("NIR", vec![(36, 0xff), (37, 0xff)]));
        }
        if let Some(at) =
            [None, None, None, None, Some(28), Some(34), None, None, None, Some(30), Some(38)][usize::from(pf)]
        {
            parts.push(("wave packet", (at..at + 29).map(|k| (k, 0xff)).collect()));
        }
        parts.push(("extra bytes", (base..len).map(|k| (k, 0xff)).collect()));
        let all: Vec<(usize, u8)> = parts.iter().flat_map(|p| p.1.clone()).collect();
        parts.push(("all of them", all));
        // Source order, and the codec's chunk order (8 x 8 x 40 m voxels in Morton order, the
        // trie's order in a voxel, chunks of 32768 points) at the tile's own scale.
        let scale = meta.scale;
        let cells: [u32; 3] = std::array::from_fn(|a| (DIRECT_VOXEL_SIZE[a] / scale[0]).round() as u32);
        let shape = Shape::new(cells);
        let lo = cloud.bounds().map(|b| b.0).unwrap_or([0.0; 3]);
        let mut order: Vec<(u64, u64, usize)> = cloud
            .positions
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q: [u32; 3] = std::array::from_fn(|a| ((p[a] - lo[a]) / scale[0]).round() as u32);
                (
                    morton(std::array::from_fn(|a| q[a] / cells[a])),
                    shape.key(std::array::from_fn(|a| q[a] % cells[a])),
                    i,
                )
            })
            .collect();
        order.sort_unstable();
        let chunked: Vec<Vec<usize>> = order.chunks(32768).map(|c| c.iter().map(|p| p.2).collect()).collect();
        let source: Vec<Vec<usize>> = (0..n).collect::<Vec<_>>().chunks(32768).map(<[usize]>::to_vec).collect();
        // Each chunk in acquisition order, with the bits of its path over the chunk's cells (see
        // src/codec/las_order.rs), decoded back and timed (one thread).
        let (mut path_bits, mut path_enc_s, mut path_dec_s) = (0usize, 0.0, 0.0);
        let mut acquired: Vec<Vec<usize>> = Vec::new();
        for run in &chunked {
            let cells: Vec<[u32; 3]> = run
                .iter()
                .map(|&i| std::array::from_fn(|a| ((cloud.positions[i][a] - lo[a]) / scale[0]).round() as u32))
                .collect();
            let mut places: Vec<u32> = (0..run.len() as u32).collect();
            places.sort_by_key(|&k| run[k as usize]);
            let returns: Option<Vec<[u8; 2]>> = cloud.returns.as_ref().map(|r| run.iter().map(|&i| r[i]).collect());
            let t = Instant::now();
            let mut enc = Encoder::new();
            pct::codec::las_order::code_path(&mut enc, &cells, returns.as_deref(), Some(&places))?;
            let coded = enc.finish();
            path_enc_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let path = pct::codec::las_order::code_path(&mut Decoder::new(&coded), &cells, returns.as_deref(), None)?;
            path_dec_s += t.elapsed().as_secs_f64();
            assert_eq!(path.as_deref(), Some(&places[..]), "the path decodes back");
            path_bits += coded.len() * 8;
            acquired.push(places.iter().map(|&k| run[k as usize]).collect());
        }
        println!(
            "  acquisition order within chunks: {:.2} bits/point; encode {:.1}, decode {:.1} Mpoints/s (one thread)",
            path_bits as f64 / n as f64,
            n as f64 / path_enc_s / 1e6,
            n as f64 / path_dec_s / 1e6
        );
        let mut ours = [[0.0f64; FIELD_NAMES.len()]; 3];
        for (k, runs) in [&source, &chunked, &acquired].into_iter().enumerate() {
            for run in runs {
                let c = cost(fields, &widths, run.iter().copied());
                ours[k].iter_mut().zip(c).for_each(|(a, b)| *a += b);
            }
        }
        println!("  {:<16} {:>10} {:>12} {:>12} {:>12}", "bits/point", "LAZ", "PCT source", "PCT chunks", "PCT path");
        for (name, bytes) in &parts {
            let mut zeroed = records.clone();
            for rec in zeroed.chunks_exact_mut(len) {
                for &(k, mask) in bytes {
                    rec[k] &= !mask;
                }
            }
            let saved = laz_full as f64 - laz_len(&zeroed, pf, fields.extra_len as u16)? as f64;
            let pick = |v: &[f64; FIELD_NAMES.len()]| {
                if *name == "all of them" {
                    v.iter().sum::<f64>()
                } else {
                    FIELD_NAMES.iter().position(|f| f == name).map_or(0.0, |f| v[f])
                }
            };
            println!(
                "  {:<16} {:>10.2} {:>12.2} {:>12.2} {:>12.2}",
                name,
                saved * 8.0 / n as f64,
                pick(&ours[0]) / n as f64,
                pick(&ours[1]) / n as f64,
                pick(&ours[2]) / n as f64
            );
        }
        // The records layout (src/codec/las_records.rs): every point in source order, positions
        // and attributes, then the LAS fields in the same order (the "PCT source" column).
        let record_opts =
            pct::codec::EncodeOptions { step: meta.finest_scale(), las_fields: true, ..Default::default() };
        let record_bits = pct::codec::las_records::cost(&cloud, &record_opts);
        let line: Vec<String> = pct::codec::las_records::FIELD_NAMES
            .iter()
            .zip(record_bits)
            .map(|(name, b)| format!("{name} {:.2}", b / n as f64))
            .collect();
        let records_total = record_bits.iter().sum::<f64>() + ours[0].iter().sum::<f64>();
        println!(
            "  records layout, bits/point: {}; with the LAS fields {:.2} ({:.3} of LAZ)",
            line.join(", "),
            records_total / n as f64,
            records_total / 8.0 / laz_full as f64
        );
        // Speed: the field coder over the chunks, against laz of the whole records.
        let t = Instant::now();
        let coded: Vec<Vec<u8>> = chunked
            .iter()
            .map(|run| {
                let mut enc = Encoder::new();
                encode(&mut enc, fields, &widths, false, run.iter().copied());
                enc.finish()
            })
            .collect();
        let enc_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        for (run, bytes) in chunked.iter().zip(&coded) {
            decode(&mut Decoder::new(bytes), run.len(), u64::MAX)?;
        }
        let dec_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let laz_bytes = {
            let items = laz::LazItemRecordBuilder::default_for_point_format_id(pf, fields.extra_len as u16)?;
            let mut out = Cursor::new(Vec::new());
            laz::compress_buffer(&mut out, &records, laz::LazVlr::from_laz_items(items))?;
            out.into_inner()
        };
        let laz_enc_s = t.elapsed().as_secs_f64();
        let items = laz::LazItemRecordBuilder::default_for_point_format_id(pf, fields.extra_len as u16)?;
        let mut plain = vec![0u8; records.len()];
        let t = Instant::now();
        laz::decompress_buffer(&laz_bytes, &mut plain, laz::LazVlr::from_laz_items(items))?;
        let laz_dec_s = t.elapsed().as_secs_f64();
        assert_eq!(plain, records);
        // The whole tile through .pct (default options, its LAS fields, at its own scale), against
        // LAZ of the same records.
        let opts = pct::codec::EncodeOptions { step: meta.finest_scale(), las_fields: true, ..Default::default() };
        let t = Instant::now();
        let file = pct::codec::encode(&cloud, &opts)?;
        let pct_enc_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let back = pct::codec::decode(&file, &pct::codec::DecodeOptions::default())?;
        let pct_dec_s = t.elapsed().as_secs_f64();
        // Region queries: the chunks 60 squares of 50 m (spread over the tile) meet, in this file
        // and on the grid (1.11).
        let grid_file =
            pct::codec::encode(&cloud, &pct::codec::EncodeOptions { keep_order: Some(false), ..opts.clone() })?;
        let met = |file: &[u8]| -> Result<(f64, usize), Box<dyn std::error::Error>> {
            let c = pct::container::parse(file, &Budget::new(Limits::default()))?;
            let (lo, hi) = (c.header.bbox_min, c.header.bbox_max);
            let mut total = 0;
            for k in 0..60u32 {
                let f = |a: usize, m: u32| f64::from((k * m + 7 * a as u32) % 60) / 60.0;
                let at: [f64; 2] = std::array::from_fn(|a| lo[a] + f(a, [7, 13][a]) * (hi[a] - lo[a] - 50.0).max(0.0));
                let region =
                    pct::codec::region::Region::new([at[0], at[1], lo[2]], [at[0] + 50.0, at[1] + 50.0, hi[2]])?;
                total += c.chunks.iter().filter(|ch| region.may_hold(&c.header, &ch.entry)).count();
            }
            Ok((total as f64 / 60.0, c.chunks.len()))
        };
        let ((here, of), (grid, grid_of)) = (met(&file)?, met(&grid_file)?);
        println!(
            "  a 50 x 50 m square meets {here:.1} of {of} chunks (on the grid {grid:.1} of {grid_of}); grid file {} bytes",
            grid_file.len()
        );
        assert_eq!(back.cloud.len(), n);
        // Exact: the decoded tile written as LAS has the source's records (every byte of every
        // record, as the `las` crate reads both), and the same ones in the same order within each
        // chunk that codes its acquisition order.
        let mut out = tempfile::tempfile()?;
        pct::formats::write(&back.cloud, Format::Las, Default::default(), out.try_clone()?)?;
        let mut written = Vec::new();
        out.seek(SeekFrom::Start(0))?;
        out.read_to_end(&mut written)?;
        let mut again = las::Reader::new(Cursor::new(written))?;
        let decoded = again.read_points(n as u64)?;
        let mut got: Vec<&[u8]> = decoded.raw_bytes().chunks_exact(len).collect();
        let mut want: Vec<&[u8]> = records.chunks_exact(len).collect();
        let in_source_order = got == want;
        got.sort_unstable();
        want.sort_unstable();
        let exact = if got == want { "every record exact" } else { "RECORDS DIFFER" };
        println!(
            "  decoded: {exact}{}, version 1.{}",
            if in_source_order { ", in the source's order" } else { "" },
            back.header.version_minor
        );
        println!(
            "  whole tile: .pct {} bytes ({:.3} of LAZ of the records, {:.2} bits/point); encode {:.2} s, decode {:.2} s \
             (all threads); laz {:.2} s / {:.2} s (one thread)",
            file.len(),
            file.len() as f64 / laz_full as f64,
            file.len() as f64 * 8.0 / n as f64,
            pct_enc_s,
            pct_dec_s,
            laz_enc_s,
            laz_dec_s
        );
        println!(
            "  speed (Mpoints/s): PCT fields encode {:.1} decode {:.1}; laz whole records compress {:.1} decompress {:.1}",
            n as f64 / enc_s / 1e6,
            n as f64 / dec_s / 1e6,
            n as f64 / laz_enc_s / 1e6,
            n as f64 / laz_dec_s / 1e6
        );
    }
    Ok(())
}
