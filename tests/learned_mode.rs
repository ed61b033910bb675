//! The `learned` voxel mode end to end: embedded model, mode decision, model hash in the header,
//! decoding by hash, `--model` files, and errors for models a decoder does not have.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::formats::{read, Format};
use pct::learned::{self, format, Model, ModelConfig, ModelFile};
use pct::{Budget, Limits, PointCloud};
use std::sync::Arc;

fn sample() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/ouster-os0-32.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

fn shipped() -> Arc<Model> {
    let m = learned::embedded_for_code_len(18).expect("the l = 18 model is shipped");
    Arc::new(m.load().unwrap())
}

/// A coarse step, where learned voxels can pay off, and a rate weight that lets them.
fn learned_opts(model: Arc<Model>, threads: usize) -> EncodeOptions {
    EncodeOptions { step: 0.3, learned: Some(model), rd_lambda: 2.0, threads, chunk_points: 4096, ..Default::default() }
}

#[test]
fn learned_voxels_round_trip_with_the_model_hash() {
    let cloud = sample();
    let model = shipped();
    let bytes = encode(&cloud, &learned_opts(model.clone(), 1)).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert_eq!(d.header.model_hash, model.hash());
    assert!(d.modes[1] > 0, "some voxels are learned: {:?}", d.modes);
    assert!(d.modes[0] > 0, "small voxels stay direct: {:?}", d.modes);
    assert_eq!(d.cloud.len(), cloud.len(), "learned voxels keep their point counts");
    assert_eq!(d.cloud.intensity.as_ref().map(Vec::len), Some(cloud.len()));
    // Learned points stay near the input: no stray points beyond a few voxel sizes.
    let dist = pct::metrics::distortion(&cloud.positions, &d.cloud.positions);
    assert!(dist.hausdorff < 5.0, "hausdorff {}", dist.hausdorff);
}

#[test]
fn learned_encoding_does_not_depend_on_threads() {
    let cloud = sample();
    let model = shipped();
    let one = encode(&cloud, &learned_opts(model.clone(), 1)).unwrap();
    let two = encode(&cloud, &learned_opts(model, 2)).unwrap();
    assert_eq!(one, two);
    let a = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap();
    let b = decode(&one, &DecodeOptions { threads: 2, ..Default::default() }).unwrap();
    assert_eq!(a.cloud, b.cloud);
}

#[test]
fn a_model_the_decoder_lacks_is_named_and_model_files_work() {
    // A model that is not embedded: random weights of the paper's configuration.
    let file = ModelFile::random(ModelConfig::paper(9), 7);
    let bytes = format::write(&file).unwrap();
    let model = Arc::new(Model::from_bytes(&bytes).unwrap());
    let cloud = sample();
    let mut opts = learned_opts(model.clone(), 1);
    opts.rd_lambda = 1e6; // make learned voxels win whatever the random model does
    let pct = encode(&cloud, &opts).unwrap();
    let e = decode(&pct, &DecodeOptions::default()).unwrap_err().to_string();
    assert!(e.contains(&learned::hash_hex(&model.hash())), "{e}");
    assert!(e.contains("--model"), "{e}");
    let d = decode(&pct, &DecodeOptions { model: Some(model), ..Default::default() }).unwrap();
    assert!(d.modes[1] > 0);
    assert_eq!(d.cloud.len(), cloud.len());
}

#[test]
fn direct_only_files_carry_no_model_hash() {
    let bytes = encode(&sample(), &EncodeOptions::default()).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert_eq!(d.header.model_hash, [0; 32]);
    assert_eq!(d.modes[1], 0);
}

#[test]
fn a_file_without_learned_voxels_names_no_model() {
    // With no weight on rate, the learned voxels' larger error always loses.
    let opts = EncodeOptions { learned: Some(shipped()), rd_lambda: 0.0, ..Default::default() };
    let bytes = encode(&sample(), &opts).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert_eq!(d.modes[1], 0);
    assert_eq!(d.header.model_hash, [0; 32]);
    assert_eq!(bytes, encode(&sample(), &EncodeOptions::default()).unwrap(), "identical to a direct-only file");
}
