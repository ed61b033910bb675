use super::*;

fn small_config() -> ModelConfig {
    // The paper's configuration, narrowed so that tests run in milliseconds.
    ModelConfig { hidden: 8, norm_hidden: 8, dec_hidden: [16, 16], decoder_points: 32, ..ModelConfig::paper(9) }
}

fn model(config: ModelConfig, seed: u64) -> (Vec<u8>, Model) {
    let bytes = format::write(&ModelFile::random(config, seed)).expect("write");
    let m = Model::from_bytes(&bytes).expect("parse");
    (bytes, m)
}

fn voxel(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut r = SplitMix64(seed);
    (0..n).map(|_| [r.next_f32(), r.next_f32(), r.next_f32() * 3.0]).collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn round_trip_and_hash() {
    let (bytes, m) = model(small_config(), 1);
    assert_eq!(m.hash(), model_hash(&bytes));
    assert_eq!(hash_hex(&m.hash()).len(), 64);
    assert_eq!(hash_hex(&[0; 32]), "none", "the header's mark for no model");
    let reparsed = format::parse(&bytes).expect("parse");
    assert_eq!(format::write(&reparsed).expect("write"), bytes);
    // A different seed gives a different file and hash.
    let (other, _) = model(small_config(), 2);
    assert_ne!(model_hash(&other), m.hash());
}

#[test]
fn encoder_is_translation_invariant() {
    for agg in [Aggregation::Mean, Aggregation::Max] {
        for normalization in [true, false] {
            let cfg = ModelConfig {
                aggregation: agg,
                normalization,
                norm_hidden: if normalization { 8 } else { 0 },
                ..small_config()
            };
            let (_, m) = model(cfg, 3);
            let pts = voxel(40, 7);
            let shift = [0.75f32, -0.5, 4.0];
            let moved: Vec<[f32; 3]> =
                pts.iter().map(|p| [p[0] + shift[0], p[1] + shift[1], p[2] + shift[2]]).collect();
            let (n0, c0) = m.encode_voxel(&pts).expect("encode");
            let (n1, c1) = m.encode_voxel(&moved).expect("encode");
            assert!(max_abs_diff(&c0, &c1) < 1e-4, "{agg:?} {normalization}: {c0:?} vs {c1:?}");
            assert!(max_abs_diff(&n0.scale, &n1.scale) < 1e-4);
            assert!(max_abs_diff(&n0.rotation, &n1.rotation) < 1e-4);
            for (a, &d) in shift.iter().enumerate() {
                assert!((n1.centre[a] - n0.centre[a] - d).abs() < 1e-4);
            }
            // And the code does depend on the shape.
            let (_, c2) = m.encode_voxel(&voxel(40, 8)).expect("encode");
            assert!(max_abs_diff(&c0, &c2) > 1e-4);
        }
    }
}

#[test]
fn encoder_is_permutation_invariant() {
    let (_, m) = model(small_config(), 4);
    let pts = voxel(30, 9);
    let mut rev = pts.clone();
    rev.reverse();
    let (_, c0) = m.encode_voxel(&pts).expect("encode");
    let (_, c1) = m.encode_voxel(&rev).expect("encode");
    assert!(max_abs_diff(&c0, &c1) < 1e-4);
}

#[test]
fn decoder_emits_exactly_the_requested_count() {
    for decoder in [DecoderKind::FullyConnected, DecoderKind::FoldingNet] {
        let (_, m) = model(ModelConfig { decoder, ..small_config() }, 5);
        let pts = voxel(20, 11);
        let (norm, code) = m.encode_voxel(&pts).expect("encode");
        for n in [1, 2, 20, 32] {
            let out = m.decode_voxel(&norm, &code, n).expect("decode");
            assert_eq!(out.len(), n);
            assert!(out.iter().flatten().all(|v| v.is_finite()));
        }
        assert!(m.decode_voxel(&norm, &code, 33).is_err());
        assert!(m.decode_voxel(&norm, &code[1..], 4).is_err());
        assert_eq!(m.decode_voxel(&norm, &code, 0).expect("decode").len(), 0);
    }
}

#[test]
fn tiny_and_bad_voxels() {
    let (_, m) = model(small_config(), 6);
    // One and two points: fewer neighbours than any K but the first.
    for n in [1, 2, 3] {
        let (_, code) = m.encode_voxel(&voxel(n, 12)).expect("encode");
        assert!(code.iter().all(|v| v.is_finite()));
    }
    assert!(m.encode_voxel(&[]).is_err());
    assert!(m.encode_voxel(&[[0.0, f32::NAN, 0.0]]).is_err());
}

#[test]
fn normalization_round_trip() {
    let q = [0.9f32, 0.1, -0.3, 0.2];
    let norm = (q.iter().map(|v| v * v).sum::<f32>()).sqrt();
    let n = Normalization { centre: [1.0, 2.0, 3.0], scale: [0.5, 2.0, 0.1], rotation: q.map(|v| v / norm) };
    let r = n.rotation_matrix();
    // Orthonormal.
    for a in 0..3 {
        for b in 0..3 {
            let dot: f32 = (0..3).map(|k| r[a][k] * r[b][k]).sum();
            assert!((dot - if a == b { 1.0 } else { 0.0 }).abs() < 1e-5);
        }
    }
    let p = [1.3f32, 1.7, 3.4];
    let back = n.from_model_frame(n.to_model_frame(p));
    assert!(max_abs_diff(&p, &back) < 1e-5, "{back:?}");
}

#[test]
fn parser_rejects_every_truncation() {
    let (bytes, _) = model(small_config(), 7);
    for len in 0..bytes.len() {
        assert!(format::parse(&bytes[..len]).is_err(), "accepted a {len}-byte prefix");
    }
    let mut long = bytes.clone();
    long.push(0);
    assert_eq!(format::parse(&long).err(), Some(ModelError::TrailingBytes(1)));
}

#[test]
fn parser_rejects_corrupt_headers_and_tensors() {
    let (bytes, _) = model(small_config(), 8);
    let corrupt = |at: usize, v: u8| {
        let mut b = bytes.clone();
        b[at] = v;
        format::parse(&b)
    };
    assert_eq!(corrupt(0, b'X').err(), Some(ModelError::BadMagic));
    assert_eq!(corrupt(8, 2).err(), Some(ModelError::UnsupportedVersion(2)));
    // code_len = 0.
    let mut b = bytes.clone();
    b[10] = 0;
    b[11] = 0;
    assert!(matches!(format::parse(&b), Err(ModelError::BadField { field: "code_len", .. })));
    // K values not increasing (offset 25 holds K[0] = 1, 26 holds 4).
    assert!(matches!(corrupt(26, 1), Err(ModelError::BadField { field: "K values", .. })));
    assert!(matches!(corrupt(25, 0), Err(ModelError::BadField { field: "K value", .. })));
    // Unknown aggregation / flags.
    assert!(matches!(corrupt(29, 7), Err(ModelError::BadField { field: "aggregation", .. })));
    assert!(matches!(corrupt(32, 0x80), Err(ModelError::BadField { field: "flags", .. })));
    // First tensor's name ("norm.p1.w" starts at 33 + 4 + 1).
    let err = corrupt(38, b'x').err();
    assert!(matches!(err, Some(ModelError::BadTensor { index: 0, .. })), "{err:?}");
    // A NaN weight: the last 4 bytes are the last f32.
    let mut b = bytes.clone();
    let end = b.len();
    b[end - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    let err = format::parse(&b).err();
    assert!(matches!(err, Some(ModelError::BadTensor { .. })), "{err:?}");
    // Error messages name what is wrong.
    let msg = corrupt(29, 7).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(msg.contains("aggregation"), "{msg}");
}

#[test]
fn parser_never_panics_on_flipped_bytes() {
    let (bytes, _) =
        model(ModelConfig { dec_hidden: [4, 4], decoder_points: 4, hidden: 4, norm_hidden: 4, ..small_config() }, 9);
    // Every byte of the header and first tensors, a few values each: an error or a valid model.
    for at in 0..bytes.len().min(400) {
        for v in [0u8, 1, 0x7f, 0xff] {
            let mut b = bytes.clone();
            b[at] = v;
            if let Ok(m) = Model::from_bytes(&b) {
                let (norm, code) = m.encode_voxel(&voxel(5, 1)).expect("encode");
                let _ = m.decode_voxel(&norm, &code, 3);
            }
        }
    }
}

#[test]
fn embedded_models_parse_and_match_their_hashes() {
    let mut lengths: Vec<usize> = embedded_models().iter().map(|m| m.code_len).collect();
    lengths.dedup();
    assert_eq!(lengths, [9, 18, 36, 72], "the paper's four code lengths are shipped, grouped by length");
    for e in embedded_models() {
        let m = e.load().expect("embedded model parses");
        assert_eq!(m.code_len(), e.code_len);
        assert_eq!(hash_hex(&m.hash()), e.sha256_hex, "{}", e.name);
        assert!(e.bytes.len() < 5 << 20, "{} is over 5 MB", e.name);
        assert_eq!(embedded_named(e.name).map(|x| x.sha256_hex), Some(e.sha256_hex));
        let current = embedded_for_code_len(e.code_len).expect("a current model per length");
        assert!(
            embedded_models().iter().position(|x| x.name == current.name)
                <= embedded_models().iter().position(|x| x.name == e.name)
        );
        // The trained model beats the trivial reconstruction (every point at the centroid, MSE
        // 0.0105 m^2 for this 0.7 m x 0.7 m planar patch) by a wide margin.
        let plane: Vec<[f32; 3]> = (0..64).map(|i| [(i % 8) as f32 * 0.1, (i / 8) as f32 * 0.1, 0.2]).collect();
        let (norm, code) = m.encode_voxel(&plane).expect("encode");
        let dec = m.decode_voxel(&norm, &code, plane.len()).expect("decode");
        let nearest = |p: &[f32; 3]| {
            dec.iter().map(|q| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>()).fold(f32::MAX, f32::min)
        };
        let mse = plane.iter().map(nearest).sum::<f32>() / plane.len() as f32;
        let centroid_mse = 2.0 * 0.01 * 63.0 / 12.0;
        assert!(mse < 0.5 * centroid_mse, "{}: plane MSE {mse}", e.name);
        assert_eq!(find_embedded(&m.hash()).map(|x| x.name), Some(e.name));
    }
}
