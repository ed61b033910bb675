//! Tests of the container: parsing, writing, truncation, checksums and limits.

use super::*;
use crate::limits::Limits;

fn header() -> Header {
    Header {
        version_minor: 0,
        point_count: 3,
        voxel_count: 2,
        chunk_count: 0,
        partition: 0,
        attributes: 0,
        source_format: 1,
        origin: [1.0, 2.0, 3.0],
        bbox_min: [1.0, 2.0, 3.0],
        bbox_max: [4.0, 5.0, 6.0],
        step: 0.01,
        voxel_cells: [100, 100, 1000],
        intensity_min: 0.0,
        intensity_step: 0.0,
        colour_bits: 0,
        model_hash: [0; 32],
        learned_quant: None,
        context_table: None,
    }
}

fn entry() -> IndexEntry {
    IndexEntry { section_offset: 0, voxel_count: 2, point_count: 3, voxel_min: [0, 0, 0], voxel_max: [1, 0, 0] }
}

#[test]
fn section_tags_are_named_in_words_or_hex() {
    assert_eq!(tag_name(b"LASM"), "\"LASM\"");
    assert_eq!(tag_name(&[0x2e, 0xa0, 0x52, 0x9c]), "0x2e 0xa0 0x52 0x9c");
    assert_eq!(tag_name(b"a b\n"), "0x61 0x20 0x62 0x0a");
}

#[test]
fn container_round_trip_with_las_metadata() {
    let las = LasMetadata {
        version: (1, 4),
        point_format: 6,
        scale: [0.01; 3],
        offset: [500000.0, 4e6, 0.0],
        system_identifier: "PCT test".into(),
        vlrs: vec![LasVlr {
            user_id: "LASF_Projection".into(),
            record_id: 2112,
            description: "WKT".into(),
            data: b"PROJCS[]".to_vec(),
        }],
        creation: Some((40, 2020)),
        ..LasMetadata::default()
    };
    let bytes = write(&header(), Some(&las), None, None, &[(entry(), vec![1, 2, 3, 4])]);
    let c = parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!(c.las.as_ref(), Some(&las));
    assert_eq!(c.chunks.len(), 1);
    assert_eq!(c.chunks[0].payload, &[1, 2, 3, 4]);
    assert_eq!(c.header.bbox_max, [4.0, 5.0, 6.0]);
    assert_eq!(c.header.attributes, ATTR_LAS_METADATA);
    // A scale or offset a LAS writer cannot use is an error naming the field (found by
    // fuzz/differential: a NaN offset even made two decodings of one file compare unequal).
    for (scale, offset) in [(0.0, 0.0), (f64::NAN, 0.0), (0.01, f64::NAN), (0.01, f64::INFINITY)] {
        let bad = LasMetadata { scale: [0.01, scale, 0.01], offset: [0.0, offset, 0.0], ..las.clone() };
        let bytes = write(&header(), Some(&bad), None, None, &[(entry(), vec![1, 2, 3, 4])]);
        let e = parse(&bytes, &Budget::new(Limits::default())).unwrap_err();
        assert!(matches!(e, ContainerError::Malformed { field: "LASM scale/offset", .. }), "{e}");
    }
}

#[test]
fn refinement_section_is_read_once_before_the_index() {
    let bytes = write(&header(), None, Some(1), None, &[(entry(), vec![9; 10])]);
    let c = parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!(c.refine, Some(1));
    assert_eq!(c.sections[0].0, TAG_REFINE);
    // A filter this build does not know is still parsed; the codec ignores it (spec §10.1).
    let future = write(&header(), None, Some(200), None, &[(entry(), vec![9; 10])]);
    assert_eq!(parse(&future, &Budget::new(Limits::default())).unwrap().refine, Some(200));
    let plain = write(&header(), None, None, None, &[(entry(), vec![9; 10])]);
    assert_eq!(parse(&plain, &Budget::new(Limits::default())).unwrap().refine, None);
    // Two bytes of payload: a malformed rfin names itself.
    let mut two = plain[..FILE_HEADER_SIZE].to_vec();
    push_section(&mut two, TAG_REFINE, 0, &[1, 1], 2);
    two.extend_from_slice(&write(&header(), None, None, None, &[(entry(), vec![9; 10])])[FILE_HEADER_SIZE..]);
    let e = parse(&two, &Budget::new(Limits::default())).unwrap_err();
    assert!(matches!(e, ContainerError::Malformed { field: "rfin", .. }), "{e}");
}

#[test]
fn density_section_is_read_once_before_the_index() {
    let d = Density { centre: [0.5, -1.0, 2.0], half_side: 20, counts: vec![1, 7, 3] };
    let bytes = write(&header(), None, Some(3), Some(&d), &[(entry(), vec![9; 10])]);
    let c = parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!(c.density.as_ref(), Some(&d));
    assert_eq!((c.header.version_minor, c.sections[1].0), (3, TAG_DENSITY));
    let good = d.to_bytes();
    // The file with another dens payload: in place when as long (the index stays right), else
    // in a file whose index is off, which must fail at the dens section first.
    let dens_at = bytes.len() - (32 + 10) - (32 + INDEX_ENTRY_SIZE) - (32 + good.len());
    let section = |payload: &[u8]| {
        let mut f = bytes[..dens_at].to_vec();
        push_section(&mut f, TAG_DENSITY, 0, payload, payload.len());
        f.extend_from_slice(&bytes[dens_at + 32 + good.len()..]);
        parse(&f, &Budget::new(Limits::default())).map(|c| c.density)
    };
    let mut other_kind = good.clone();
    other_kind[0] = 2;
    // A kind this build does not know is ignored; a malformed kind 1 names its field.
    assert_eq!(section(&other_kind).unwrap(), None);
    assert_eq!(section(&good).unwrap(), Some(d.clone()));
    let field = |p: &[u8]| match section(p) {
        Err(ContainerError::Malformed { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    assert_eq!(field(&[]), "dens");
    assert_eq!(field(&good[..20]), "dens");
    assert_eq!(field(&good[..good.len() - 1]), "dens bin_count");
    let mut zero_bins = good[..27].to_vec();
    zero_bins[26] = 0;
    assert_eq!(field(&zero_bins), "dens bin_count");
    for bad in [0, 51, 255] {
        let mut half = good.clone();
        half[25] = bad;
        assert_eq!(field(&half), "dens half_side");
    }
    let mut zero = good.clone();
    zero[28] = 0;
    assert_eq!(field(&zero), "dens counts");
    let mut nan = good.clone();
    nan[1..9].copy_from_slice(&f64::NAN.to_le_bytes());
    assert_eq!(field(&nan), "dens centre");
    // Twice, or after the index: out of order.
    let mut twice = bytes[..FILE_HEADER_SIZE].to_vec();
    push_section(&mut twice, TAG_DENSITY, 0, &good, good.len());
    twice.extend_from_slice(&bytes[FILE_HEADER_SIZE..]);
    let e = parse(&twice, &Budget::new(Limits::default())).unwrap_err();
    assert!(e.to_string().contains("dens repeated"), "{e}");
}

#[test]
fn every_truncation_is_an_error() {
    let bytes = write(&header(), None, None, None, &[(entry(), vec![9; 10])]);
    for n in 0..bytes.len() {
        assert!(parse(&bytes[..n], &Budget::new(Limits::default())).is_err(), "prefix {n} parsed");
    }
}

#[test]
fn flipped_payload_byte_is_a_checksum_error() {
    let mut bytes = write(&header(), None, None, None, &[(entry(), vec![9; 10])]);
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let e = parse(&bytes, &Budget::new(Limits::default())).unwrap_err();
    assert!(matches!(e, ContainerError::Checksum { .. }), "{e}");
    assert!(e.to_string().contains("CHNK"), "{e}");
}

#[test]
fn header_claiming_too_many_points_hits_the_limit() {
    let mut h = header();
    h.point_count = 1 << 40;
    h.voxel_count = 1 << 30;
    let bytes = write(&h, None, None, None, &[]);
    let e = parse(&bytes, &Budget::new(Limits::default())).unwrap_err();
    assert!(matches!(e, ContainerError::Limit(_)), "{e}");
}

#[test]
fn wrong_magic_and_version_are_named() {
    let mut bytes = write(&header(), None, None, None, &[(entry(), vec![])]);
    bytes[8] = 2;
    let e = parse(&bytes, &Budget::new(Limits::default())).unwrap_err();
    assert!(e.to_string().contains("version 2.1"), "{e}");
    bytes[0] = b'X';
    let e = parse(&bytes, &Budget::new(Limits::default())).unwrap_err();
    assert!(matches!(e, ContainerError::BadMagic { .. }), "{e}");
}

/// Patches header bytes and reseals the header CRC.
fn patched(bytes: &[u8], at: usize, new: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[at..at + new.len()].copy_from_slice(new);
    let crc = crc32fast::hash(&b[..184]);
    b[184..188].copy_from_slice(&crc.to_le_bytes());
    b
}

fn malformed_field(bytes: &[u8]) -> (u64, &'static str) {
    match parse(bytes, &Budget::new(Limits::default())) {
        Err(ContainerError::Malformed { offset, field, .. }) => (offset, field),
        other => panic!("expected a malformed-field error, got {other:?}"),
    }
}

#[test]
fn learned_quant_round_trips_and_is_validated() {
    let mut h = header();
    h.model_hash = [7; 32];
    h.learned_quant = Some(LearnedQuant { centre_log2: -3, log_scale_bits: 2, quat_bits: 5, code_bits: 15 });
    let bytes = write(&h, None, None, None, &[(entry(), vec![])]);
    assert_eq!(&bytes[132..136], &[0xfd, 2, 5, 15]);
    let parsed = parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!(parsed.header.learned_quant, h.learned_quant);
    assert!((h.learned_quant.unwrap().centre_step(0.4) - 0.05).abs() < 1e-15);

    assert_eq!(malformed_field(&patched(&bytes, 132, &[13])), (132, "learned_quant.centre_log2"));
    assert_eq!(malformed_field(&patched(&bytes, 132, &[(-13i8) as u8])), (132, "learned_quant.centre_log2"));
    assert_eq!(malformed_field(&patched(&bytes, 133, &[16])), (133, "learned_quant.log_scale_bits"));
    assert_eq!(malformed_field(&patched(&bytes, 134, &[16])), (134, "learned_quant.quat_bits"));
    assert_eq!(malformed_field(&patched(&bytes, 135, &[200])), (135, "learned_quant.code_bits"));
    // Learned voxels of the pre-release 1.0 layout are refused, not misread.
    assert_eq!(malformed_field(&patched(&bytes, 10, &[0, 0])), (10, "version_minor"));
    // Without a model, the field must be zero; a 1.0 file without a model still decodes.
    let plain = write(&header(), None, None, None, &[(entry(), vec![])]);
    assert_eq!(malformed_field(&patched(&plain, 135, &[1])), (132, "learned_quant"));
    let v10_bytes = patched(&plain, 10, &[0, 0]);
    let v10 = parse(&v10_bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!((v10.header.version_minor, v10.header.learned_quant), (0, None));
}

#[test]
fn intensities_by_cell_need_intensity_and_make_a_1_4_file() {
    let mut h = header();
    h.attributes = ATTR_INTENSITY | ATTR_INTENSITY_BY_CELL;
    let bytes = write(&h, None, None, None, &[(entry(), vec![])]);
    let parsed = parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert!(parsed.header.has_intensity() && parsed.header.intensity_by_cell());
    assert_eq!(parsed.header.version_minor, 4, "the oldest minor version with bit 2");
    h.attributes = ATTR_INTENSITY;
    let plain = write(&h, None, None, None, &[(entry(), vec![])]);
    assert_eq!(parse(&plain, &Budget::new(Limits::default())).unwrap().header.version_minor, 1);
    // Bit 2 alone means nothing to code it with; bit 7 is unknown.
    assert_eq!(malformed_field(&patched(&bytes, 37, &[ATTR_INTENSITY_BY_CELL])), (37, "attributes"));
    assert_eq!(malformed_field(&patched(&bytes, 37, &[ATTR_INTENSITY | 128])), (37, "attributes"));
}

#[test]
fn colour_makes_a_1_6_file_and_needs_its_depth() {
    for bits in [8, 16] {
        let mut h = header();
        (h.attributes, h.colour_bits) = (ATTR_COLOUR | ATTR_INTENSITY, bits);
        let bytes = write(&h, None, None, None, &[(entry(), vec![])]);
        let parsed = parse(&bytes, &Budget::new(Limits::default())).unwrap();
        assert!(parsed.header.has_colour() && parsed.header.has_intensity());
        assert_eq!((parsed.header.colour_bits, parsed.header.version_minor), (bits, 6));
        for bad in [0, 7, 12, 255] {
            assert_eq!(malformed_field(&patched(&bytes, 39, &[bad])), (39, "colour_bits"), "{bad}");
        }
        // Colour bits without attribute bit 6.
        assert_eq!(malformed_field(&patched(&bytes, 37, &[ATTR_INTENSITY])), (39, "colour_bits"));
    }
    assert!(!header().has_colour());
}

#[test]
fn classification_and_returns_make_a_1_5_file_with_or_without_intensity() {
    for attributes in [
        ATTR_CLASSIFICATION,
        ATTR_RETURNS,
        ATTR_FLAGS,
        ATTR_INTENSITY | ATTR_INTENSITY_BY_CELL | ATTR_CLASSIFICATION | ATTR_RETURNS | ATTR_FLAGS,
    ] {
        let mut h = header();
        h.attributes = attributes;
        let bytes = write(&h, None, None, None, &[(entry(), vec![])]);
        let parsed = parse(&bytes, &Budget::new(Limits::default())).unwrap();
        assert_eq!(parsed.header.has_classification(), attributes & ATTR_CLASSIFICATION != 0);
        assert_eq!(parsed.header.has_returns(), attributes & ATTR_RETURNS != 0);
        assert_eq!(parsed.header.has_flags(), attributes & ATTR_FLAGS != 0);
        assert_eq!(parsed.header.has_intensity(), attributes & ATTR_INTENSITY != 0);
        assert_eq!(parsed.header.version_minor, 5, "the oldest minor version with bit 3");
    }
    assert!(!header().has_classification() && !header().has_returns() && !header().has_flags());
}
