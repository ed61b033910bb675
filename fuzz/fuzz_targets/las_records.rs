//! LAS records round trip: a cloud of any point format (0 - 10) with any extra bytes, made from
//! the input bytes, written as LAS or LAZ and read back, must have the same records (every field,
//! spec §5 and `formats::las`); its LAS fields coded by the chunk coder (spec §8.11) in a
//! scrambled order must decode to the same fields in that order; that order coded as an
//! acquisition order over the points' cells (§8.11.9) must decode to itself; the input decoded as
//! an acquisition order gives an error or a path of every point once, never a panic; and the
//! cloud in the records layout (§8.12) decodes to the same records in their order.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::{decode, encode, las_fields, las_order, DecodeOptions, EncodeOptions};
use pct::entropy::{Decoder, Encoder};
use pct::formats::{read, write, Format, WriteOptions};
use pct::las_fields::{Layout, Record, WAVE_LEN};
use pct::{Budget, LasFields, LasMetadata, Limits, PointCloud};
use std::io::{Read, Seek, SeekFrom};

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let point_format = data[0] % 11;
    let extra = usize::from(data[1] % 12);
    let laz = data[2] & 1 == 1;
    let l = Layout::of(point_format).unwrap();
    let per_point = 16 + WAVE_LEN + extra;
    let mut cloud = PointCloud::default();
    let mut fields = LasFields::new(point_format, extra);
    let (mut class, mut returns, mut flags, mut colour) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for p in data[3..].chunks_exact(per_point) {
        let u16_at = |k: usize| u16::from_le_bytes([p[k], p[k + 1]]);
        cloud.positions.push([f64::from(p[0]) * 0.01, f64::from(p[1]) * 0.01, f64::from(u16_at(2)) * 0.01]);
        let returns_max = if l.extended { 15 } else { 7 };
        class.push(if l.extended { p[4] } else { p[4] & 31 });
        returns.push([p[5] & returns_max, p[5] >> 4 & returns_max]);
        flags.push(if l.extended { p[6] & 15 } else { p[6] & 7 });
        colour.push([u16_at(7), u16_at(9), u16_at(11)]);
        fields.push(&Record {
            gps_time: u64::from_le_bytes(std::array::from_fn(|k| p[(k * 3) % 16])),
            scan_angle: if l.extended { u16_at(12) as i16 } else { i16::from(p[12] as i8) },
            user_data: p[13],
            point_source_id: u16_at(14),
            scan: p[6] >> 4 & if l.extended { 15 } else { 3 },
            nir: u16_at(13),
            wave: std::array::from_fn(|k| p[16 + k]),
            extra: &p[16 + WAVE_LEN..],
        });
    }
    let n = cloud.positions.len();
    cloud.intensity = Some((0..n).map(|i| (i * 37 % 65536) as f32).collect());
    cloud.classification = Some(class);
    cloud.returns = Some(returns);
    cloud.flags = Some(flags);
    cloud.colour = [2, 3, 5, 7, 8, 10].contains(&point_format).then_some(colour);
    cloud.las = Some(LasMetadata { version: (1, 4), point_format, scale: [0.01; 3], ..LasMetadata::default() });
    cloud.las_fields = Some(fields.clone());

    // The chunk coder, in a scrambled order: every other point backwards, then the rest.
    let order: Vec<usize> = (0..n).rev().step_by(2).chain((0..n).rev().skip(1).step_by(2)).collect();
    let widths = las_fields::extra_widths(&[], extra);
    // With either set of models (spec §8.11; the lean ones of the records layout, §8.12.1).
    for models in [las_fields::ModelSet::Bitwise, las_fields::ModelSet::Lean] {
        let mut enc = Encoder::new();
        las_fields::encode_with(&mut enc, &fields, &widths, false, order.iter().copied(), models);
        let bytes = enc.finish();
        let (back, _) = las_fields::decode_with(&mut Decoder::new(&bytes), order.len(), u64::MAX, models)
            .expect("decodes what it coded");
        for (k, &i) in order.iter().enumerate() {
            assert_eq!(back.record(k), fields.record(i), "point {i} (coded {k}th, {models:?})");
        }
        // The input as a stream of these models: an error or records, never a panic.
        if let Ok((out, _)) = las_fields::decode_with(&mut Decoder::new(data), n, 1 << 20, models) {
            out.check(n).expect("decoded fields are consistent");
        }
    }

    // The acquisition order (spec §8.11.9): the scrambled order as a path over the points' cells.
    let global: Vec<[u64; 3]> = cloud.positions.iter().map(|p| p.map(|c| (c * 100.0).round() as u64)).collect();
    let cells = las_order::chunk_cells(&global).expect("16-bit cells fit");
    let returns = cloud.returns.as_deref();
    let places: Vec<u32> = order.iter().map(|&i| i as u32).collect();
    let mut enc = Encoder::new();
    let coded = las_order::code_path(&mut enc, &cells, returns, Some(&places)).expect("codes its own path");
    assert!(coded.as_ref().is_none_or(|p| *p == places), "the path coded is the order given");
    let bytes = enc.finish();
    let decoded = las_order::code_path(&mut Decoder::new(&bytes), &cells, returns, None).expect("decodes what it coded");
    assert_eq!(decoded, coded);
    if let Ok(Some(path)) = las_order::code_path(&mut Decoder::new(data), &cells, returns, None) {
        let mut seen = vec![false; n];
        assert!(path.iter().all(|&i| !std::mem::replace(&mut seen[i as usize], true)), "each point once");
        assert_eq!(path.len(), n);
    }

    // The records layout (spec §8.12): the cloud as read back from LAS through .pct, in chunks of
    // 7 records, decodes to the same records in the same order.
    let format = if laz { Format::Laz } else { Format::Las };
    let records = |c: &PointCloud| {
        let mut file = tempfile::tempfile().expect("a temporary file");
        write(c, Format::Las, WriteOptions::default(), file.try_clone().expect("clone")).expect("writes");
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).and_then(|_| file.read_to_end(&mut bytes)).expect("reads back");
        bytes
    };
    if n > 0 {
        let source = records(&cloud);
        let las = read(&source, Format::Las, &Budget::new(Limits::fuzzing())).expect("reads what it wrote");
        let opts = EncodeOptions { step: 0.01, chunk_points: 7, las_fields: true, threads: 1, ..Default::default() };
        let pct = encode(&las, &opts).expect("encodes");
        let back = decode(&pct, &DecodeOptions::default()).expect("decodes what it coded");
        assert_eq!(back.header.partition, pct::container::PARTITION_RECORDS);
        assert_eq!(records(&back.cloud), records(&las), "the same records in the same order");
    }

    // The LAS writer and reader.
    let mut file = tempfile::tempfile().expect("a temporary file");
    write(&cloud, format, WriteOptions::default(), file.try_clone().expect("clone")).expect("writes");
    let mut written = Vec::new();
    file.seek(SeekFrom::Start(0)).and_then(|_| file.read_to_end(&mut written)).expect("reads back");
    let again = read(&written, format, &Budget::new(Limits::fuzzing())).expect("reads what it wrote");
    assert_eq!(again.positions, cloud.positions);
    assert_eq!(again.classification, cloud.classification);
    assert_eq!(again.returns, cloud.returns);
    assert_eq!(again.flags, cloud.flags);
    assert_eq!(again.colour, cloud.colour);
    assert_eq!(again.las_fields, cloud.las_fields);
});
