//! The lean inference path (`pct::learned`, no burn) must compute what the burn model computes,
//! for every architecture switch, on random weights and random voxels of different sizes
//! (padding, voxels with fewer points than K). Tolerance: 1e-4 relative to the largest
//! magnitude of the compared quantity (f32 sums in a different order).

use burn::tensor::Device;
use pct::learned::format::{self, Aggregation, DecoderKind, ModelFile};
use pct::learned::{graph::knn, Model, SplitMix64};
use pct_learned::model::{chamfer, HostBatch, PctModel};

mod common;
use common::{centred, close, small_config as config, voxel};

#[test]
fn lean_path_matches_burn_forward() {
    let device = Device::flex();
    let variants = [
        config(vec![1, 4, 8, 16], Aggregation::Mean, true, DecoderKind::FullyConnected),
        config(vec![1], Aggregation::Mean, true, DecoderKind::FullyConnected),
        config(vec![1, 4, 8, 16], Aggregation::Max, false, DecoderKind::FullyConnected),
        config(vec![1, 4, 8, 16], Aggregation::Mean, true, DecoderKind::FoldingNet),
    ];
    for (vi, cfg) in variants.into_iter().enumerate() {
        let file = ModelFile::random(cfg.clone(), 100 + vi as u64);
        let bytes = format::write(&file).expect("write");
        let lean = Model::from_bytes(&bytes).expect("parse");
        let burn = PctModel::from_file(&file, &device);
        // Export is lossless: the burn model writes back the same file.
        assert_eq!(format::write(&burn.to_file(&cfg).expect("export")).expect("write"), bytes);

        let mut rng = SplitMix64(vi as u64);
        let sizes = [20usize, 3, 11, 1];
        let raw: Vec<Vec<[f32; 3]>> = sizes.iter().map(|&n| voxel(n, &mut rng)).collect();
        let pts: Vec<Vec<[f32; 3]>> = raw.iter().map(|p| centred(p)).collect();
        let graphs: Vec<_> = pts.iter().map(|p| knn(p, cfg.k_max())).collect();
        let views: Vec<_> = pts.iter().zip(&graphs).map(|(p, g)| (p.as_slice(), g)).collect();
        let batch = HostBatch::new(&views, cfg.k_max());
        let fwd = burn.forward(&cfg, &batch, &device);
        let code: Vec<f32> = fwd.code.into_data().try_into_vec().expect("code");
        let scale: Vec<f32> = fwd.scale.into_data().try_into_vec().expect("scale");
        let recon: Vec<f32> = fwd.recon.into_data().try_into_vec().expect("recon");
        let l = cfg.code_len;
        let m = cfg.decoder_points;
        for (v, p) in raw.iter().enumerate() {
            let (norm, lean_code) = lean.encode_voxel(p).expect("encode");
            close(&format!("variant {vi} voxel {v} code"), &lean_code, &code[v * l..(v + 1) * l]);
            close(&format!("variant {vi} voxel {v} scale"), &norm.scale, &scale[v * 3..(v + 1) * 3]);
            // Decoded points, compared in the centred frame (burn's output frame).
            let dec = lean.decode_voxel(&norm, &lean_code, p.len()).expect("decode");
            let lean_pts: Vec<f32> = dec
                .iter()
                .flat_map(|q| [q[0] - norm.centre[0], q[1] - norm.centre[1], q[2] - norm.centre[2]])
                .collect();
            close(&format!("variant {vi} voxel {v} decoded"), &lean_pts, &recon[v * m * 3..(v * m + p.len()) * 3]);
        }
    }
}

#[test]
fn chamfer_loss_matches_brute_force_and_training_reduces_it() {
    let device = Device::flex().autodiff();
    let cfg = config(vec![1, 4, 8, 16], Aggregation::Mean, true, DecoderKind::FullyConnected);
    let file = ModelFile::random(cfg.clone(), 7);
    let mut model = PctModel::from_file(&file, &device);
    let mut rng = SplitMix64(3);
    let pts: Vec<Vec<[f32; 3]>> = [16usize, 9].iter().map(|&n| centred(&voxel(n, &mut rng))).collect();
    let graphs: Vec<_> = pts.iter().map(|p| knn(p, cfg.k_max())).collect();
    let views: Vec<_> = pts.iter().zip(&graphs).map(|(p, g)| (p.as_slice(), g)).collect();
    let batch = HostBatch::new(&views, cfg.k_max());
    let total: usize = batch.counts.iter().sum();

    // The loss against a brute-force Chamfer of the first n decoded points.
    let fwd = model.forward(&cfg, &batch, &device);
    let recon: Vec<f32> = fwd.recon.clone().into_data().try_into_vec().expect("recon");
    let (cd, _) = chamfer(&batch, fwd.recon, &device);
    let cd: f32 = cd.into_scalar();
    let m = cfg.decoder_points;
    let mut want = 0f64;
    for (v, p) in pts.iter().enumerate() {
        let r: Vec<[f32; 3]> = (0..p.len()).map(|j| std::array::from_fn(|k| recon[(v * m + j) * 3 + k])).collect();
        let d =
            |a: &[f32; 3], b: &[f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)) as f64;
        for a in p {
            want += r.iter().map(|b| d(a, b)).fold(f64::INFINITY, f64::min);
        }
        for b in &r {
            want += p.iter().map(|a| d(a, b)).fold(f64::INFINITY, f64::min);
        }
    }
    assert!((cd as f64 - want).abs() <= 1e-4 * want.max(1e-6), "loss {cd} vs brute force {want}");

    // A few Adam steps on this one tiny batch must lower it (gradients reach the weights).
    let mut optim = burn::optim::AdamConfig::new().init();
    let first = cd / total as f32;
    let mut last = first;
    for _ in 0..10 {
        let fwd = model.forward(&cfg, &batch, &device);
        let (cd, _) = chamfer(&batch, fwd.recon, &device);
        let loss = cd.div_scalar(total as f32);
        last = loss.clone().into_scalar();
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-2, model, grads);
    }
    assert!(last < 0.8 * first, "loss went from {first} to {last}");
}
