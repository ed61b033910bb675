//! Training noise (`pct-train --code-noise`, `--norm-noise`): zero noise is the clean forward,
//! and a noisy forward decodes exactly what the lean path decodes from the perturbed code,
//! scale and rotation (the encoder's side stays clean). Validation quantisation with zero steps
//! is the identity.

use burn::tensor::Device;
use pct::learned::format::{self, Aggregation, DecoderKind, ModelConfig, ModelFile};
use pct::learned::{graph::knn, Model, Normalization, SplitMix64};
use pct_learned::eval::ValQuant;
use pct_learned::model::{HostBatch, Noise, NoiseWidths, PctModel};

mod common;
use common::close;

fn config(normalization: bool) -> ModelConfig {
    common::small_config(vec![1, 4, 8, 16], Aggregation::Mean, normalization, DecoderKind::FullyConnected)
}

fn centred_voxel(n: usize, rng: &mut SplitMix64) -> Vec<[f32; 3]> {
    common::centred(&common::voxel(n, rng))
}

fn vec_of<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec().expect("tensor data")
}

#[test]
fn noise_off_is_the_clean_forward_and_noisy_forward_matches_lean_decode() {
    let device = Device::flex();
    for normalization in [true, false] {
        let cfg = config(normalization);
        let file = ModelFile::random(cfg.clone(), 11);
        let lean = Model::from_bytes(&format::write(&file).expect("write")).expect("parse");
        let burn = PctModel::from_file(&file, &device);
        let mut rng = SplitMix64(5);
        let pts: Vec<Vec<[f32; 3]>> = [17usize, 4, 9].iter().map(|&n| centred_voxel(n, &mut rng)).collect();
        let graphs: Vec<_> = pts.iter().map(|p| knn(p, cfg.k_max())).collect();
        let views: Vec<_> = pts.iter().zip(&graphs).map(|(p, g)| (p.as_slice(), g)).collect();
        let batch = HostBatch::new(&views, cfg.k_max());
        let (b, l, m) = (batch.b, cfg.code_len, cfg.decoder_points);

        // Widths 0 draw nothing; all-zero noise tensors give the clean forward.
        let off = NoiseWidths::default();
        assert!(off.is_off());
        assert_eq!(off.draw(b, &cfg, &mut SplitMix64(1)), Noise::default());
        let clean = burn.forward(&cfg, &batch, &device);
        let zero =
            Noise { code: Some(vec![0.0; b * l]), log_scale: Some(vec![0.0; b * 3]), quat: Some(vec![0.0; b * 3]) };
        let z = burn.forward_noisy(&cfg, &batch, &device, Some(&zero));
        let clean_recon = vec_of(clean.recon);
        close("zero noise recon", &vec_of(z.recon), &clean_recon);

        // Noise within its widths, reproducible from the generator state.
        let widths = NoiseWidths { code: 0.5, log_scale: 0.25, quat: 1.0 / 32.0 };
        let noise = widths.draw(b, &cfg, &mut SplitMix64(42));
        assert_eq!(noise, widths.draw(b, &cfg, &mut SplitMix64(42)));
        let code_u = noise.code.clone().expect("code noise");
        assert_eq!(code_u.len(), b * l);
        assert!(code_u.iter().all(|u| u.abs() <= 0.25) && code_u.iter().any(|&u| u != 0.0));
        assert_eq!(noise.log_scale.is_some(), normalization);
        assert_eq!(noise.quat.is_some(), normalization);
        if let (Some(ls), Some(qu)) = (&noise.log_scale, &noise.quat) {
            assert!(ls.iter().all(|u| u.abs() <= 0.125) && qu.iter().all(|u| u.abs() <= 1.0 / 64.0));
        }

        // The noisy forward: the encoder's outputs are unchanged, the decoded points are the
        // lean decode of the perturbed code and normalization.
        let fwd = burn.forward_noisy(&cfg, &batch, &device, Some(&noise));
        let code = vec_of(fwd.code);
        let scale = vec_of(fwd.scale);
        let quat = vec_of(fwd.quat);
        let recon = vec_of(fwd.recon);
        close("encoder code", &code, &vec_of(clean.code));
        assert!(recon.iter().zip(&clean_recon).any(|(a, c)| (a - c).abs() > 1e-4), "noise changed nothing");
        for (v, p) in pts.iter().enumerate() {
            let noisy_code: Vec<f32> = (0..l).map(|j| code[v * l + j] + code_u[v * l + j]).collect();
            let mut s: [f32; 3] = std::array::from_fn(|k| scale[v * 3 + k]);
            let mut q: [f32; 4] = std::array::from_fn(|k| quat[v * 4 + k]);
            if let (Some(ls), Some(qu)) = (&noise.log_scale, &noise.quat) {
                s = std::array::from_fn(|k| (s[k].ln() + ls[v * 3 + k]).exp());
                for k in 0..3 {
                    q[k + 1] += qu[v * 3 + k];
                }
                let len = q.iter().map(|x| x * x).sum::<f32>().sqrt();
                q = q.map(|x| x / len);
            }
            let norm = Normalization { centre: [0.0; 3], scale: s, rotation: q };
            let dec: Vec<f32> =
                lean.decode_voxel(&norm, &noisy_code, p.len()).expect("decode").into_iter().flatten().collect();
            close(
                &format!("norm {normalization} voxel {v} noisy decode"),
                &dec,
                &recon[v * m * 3..(v * m + p.len()) * 3],
            );
        }
    }
}

#[test]
fn validation_quantisation() {
    let norm = Normalization { centre: [0.37, -1.04, 2.0], scale: [0.9, 1.3, 2.2], rotation: [0.99, 0.1, -0.05, 0.07] };
    let code = [0.3f32, -0.8, 1.26];
    let off = ValQuant { code: 0.0, log_scale: 0.0, quat: 0.0, centre: 0.0 };
    assert_eq!(off.apply(&norm, &code), (norm, code.to_vec()));
    let (qn, qc) = ValQuant::CODEC.apply(&norm, &code);
    assert_eq!(qc, vec![0.5, -1.0, 1.5]);
    for k in 0..3 {
        assert!((qn.centre[k] - norm.centre[k]).abs() <= 0.05 + 1e-6);
        assert!((qn.scale[k].ln() / 0.25 - (qn.scale[k].ln() / 0.25).round()).abs() < 1e-4);
        assert!((qn.rotation[k + 1] * 32.0 - (qn.rotation[k + 1] * 32.0).round()).abs() < 1e-4);
    }
    let len: f32 = qn.rotation.iter().map(|x| x * x).sum();
    assert!((len - 1.0).abs() < 1e-5 && qn.rotation[0] >= 0.0);
}
