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
fn learned_points_take_the_class_and_returns_of_their_nearest_input_point() {
    // Classes by height (ground below 0.5 m above the lowest point, else 1): learned voxels code
    // one class per decoded point (spec §8.6), each its piece's nearest input point's.
    let mut cloud = sample();
    let lo = cloud.positions.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    cloud.classification = Some(cloud.positions.iter().map(|p| if p[2] < lo + 0.5 { 2 } else { 1 }).collect());
    cloud.returns = Some(cloud.positions.iter().map(|p| if p[2] < lo + 0.5 { [2, 2] } else { [1, 2] }).collect());
    let bytes = encode(&cloud, &learned_opts(shipped(), 1)).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert!(d.modes[1] > 0 && d.header.has_classification(), "{:?}", d.modes);
    let classes = d.cloud.classification.as_ref().unwrap();
    assert_eq!(classes.len(), d.cloud.len());
    // Each decoded point's class is that of an input point within a few voxel sizes: the
    // majority agree with their nearest input point.
    let tree = kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&cloud.positions).unwrap();
    let nearest = tree.query_batch(&d.cloud.positions).nearest_one::<kiddo::SquaredEuclidean<f64>>().execute();
    let want = cloud.classification.as_ref().unwrap();
    let agree = nearest.iter().zip(classes).filter(|(r, &c)| want[r.item as usize] == c).count();
    assert!(agree * 100 > 95 * classes.len(), "{agree} of {}", classes.len());
    assert!(classes.contains(&2) && classes.contains(&1));
    // Returns likewise, with their classes here.
    let returns = d.cloud.returns.as_ref().unwrap();
    assert!(classes.iter().zip(returns).all(|(&c, r)| *r == if c == 2 { [2, 2] } else { [1, 2] }));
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
fn merged_files_code_learned_voxels_from_every_input_point() {
    // With merging, direct voxels keep one point per cell but a learned voxel codes (and decodes
    // to) all of its input points: the header and the index count what the decoder produces.
    let cloud = sample();
    // A steep rate weight, so that some voxels go learned despite cheap merged direct coding.
    // No density table (spec §10.3), which would add points that no count in the file names.
    let opts = EncodeOptions { merge_duplicates: true, rd_lambda: 50.0, density: false, ..learned_opts(shipped(), 1) };
    let bytes = encode(&cloud, &opts).unwrap();
    assert_eq!(bytes, encode(&cloud, &EncodeOptions { threads: 2, ..opts.clone() }).unwrap());
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert!(d.modes[1] > 0 && d.modes[0] > 0, "{:?}", d.modes);
    assert_eq!(d.cloud.len() as u64, d.header.point_count);
    let merged_only =
        decode(&encode(&cloud, &EncodeOptions { learned: None, ..opts.clone() }).unwrap(), &DecodeOptions::default())
            .unwrap();
    assert!(merged_only.cloud.len() < cloud.len(), "the sample has duplicates at 30 cm");
    assert!(
        d.cloud.len() > merged_only.cloud.len() && d.cloud.len() < cloud.len(),
        "learned voxels add their duplicates back: {} between {} and {}",
        d.cloud.len(),
        merged_only.cloud.len(),
        cloud.len()
    );
    assert_eq!(d.cloud.intensity.as_ref().map(Vec::len), Some(d.cloud.len()));
    // With the density table (spec §10.3) the same voxels go learned and direct, the direct cells
    // gain points, and the file decodes the same on any thread count.
    let dense_bytes = encode(&cloud, &EncodeOptions { density: true, ..opts.clone() }).unwrap();
    let dense = decode(&dense_bytes, &DecodeOptions::default()).unwrap();
    assert_eq!(dense.modes, d.modes);
    assert!(dense.cloud.len() > d.cloud.len(), "{} vs {}", dense.cloud.len(), d.cloud.len());
    let two = decode(&dense_bytes, &DecodeOptions { threads: 2, ..Default::default() }).unwrap();
    assert_eq!(two.cloud, dense.cloud);
    let plain = decode(&dense_bytes, &DecodeOptions { skip_refinement: true, ..Default::default() }).unwrap();
    assert_eq!(plain.cloud.len() as u64, plain.header.point_count);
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
    assert!(e.contains("neither embedded in this build nor the model given"), "{e}");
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
    // (On the grid: in scan order, spec §8.10, the file would have no voxels at all.)
    let opts = EncodeOptions { learned: Some(shipped()), rd_lambda: 0.0, scan: false, ..Default::default() };
    let bytes = encode(&sample(), &opts).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert_eq!(d.modes[1], 0);
    assert_eq!(d.header.model_hash, [0; 32]);
    let direct = EncodeOptions { voxel_size: Some(pct::codec::OFFERED_VOXEL_SIZE), scan: false, ..Default::default() };
    assert_eq!(bytes, encode(&sample(), &direct).unwrap(), "identical to a direct-only file with the same voxels");
}

/// Geometry bits per point and D1 PSNR (p = 59.70, as in `pct-eval`) of one encoding of `cloud`.
fn rate_and_psnr(cloud: &PointCloud, opts: &EncodeOptions) -> (f64, f64) {
    let bytes = encode(cloud, &EncodeOptions { intensity: false, ..opts.clone() }).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    let dist = pct::metrics::distortion(&cloud.positions, &d.cloud.positions);
    (bytes.len() as f64 * 8.0 / cloud.len() as f64, dist.d1_psnr(59.70))
}

#[test]
fn learned_voxels_beat_direct_coding_at_a_coarse_step() {
    // The property the learned mode exists for, on a sensor the models never saw (Ouster): at a
    // 20 cm grid, offering voxels to the current l = 9 model beats direct coding alone (in its own,
    // larger default voxels) in rate and distortion together: fewer bits than direct coding at a
    // 19 cm grid and a higher D1 PSNR (measured, both with refinement filter 2, spec §10.1: 1.832
    // bpp @ 62.54 dB against 1.881 bpp @ 62.05 dB; without refinement 1.820 @ 61.90 against 1.868
    // @ 60.75: the refinement moves direct points only, so it narrows the learned mode's lead).
    let cloud = sample();
    let f2 = Some(pct::codec::refine::FILTER_MLP_2);
    // (On the grid: at 19 cm this sweep is smaller still in scan order, spec §8.10.)
    let direct = EncodeOptions { step: 0.19, refine: f2, scan: false, ..Default::default() };
    let model = Arc::new(learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let mixed = EncodeOptions { step: 0.2, learned: Some(model), refine: f2, ..Default::default() };
    let (bpp_direct, psnr_direct) = rate_and_psnr(&cloud, &direct);
    let (bpp_mixed, psnr_mixed) = rate_and_psnr(&cloud, &mixed);
    assert!(bpp_mixed < bpp_direct, "{bpp_mixed} bpp against {bpp_direct}");
    assert!(psnr_mixed > psnr_direct + 0.25, "{psnr_mixed} dB against {psnr_direct}");
}

#[test]
fn with_spreading_the_mode_decision_weighs_refined_direct_voxels() {
    // Refinement filter 3 spreads a cell's duplicates, which a learned piece never needed. The mode
    // decision weighs a direct voxel by its refined points, so on this sensor at 20 cm it leaves
    // direct coding (nearly) every voxel: the file is as good as direct coding, and pays only for
    // the smaller voxels the model is offered (measured: 1.808 bpp @ 63.15 dB against 1.801 @
    // 63.15, 1.837 @ 63.15 in 1 x 1 x 10 m voxels; when direct voxels were weighed by a fixed share
    // of their cells' error, the mode decision lost 0.3 dB, 1.829 @ 62.83). Why pct-enc offers no
    // model by default.
    let cloud = sample();
    let model = Arc::new(learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let direct = EncodeOptions { step: 0.2, ..Default::default() };
    let mixed = EncodeOptions { step: 0.2, learned: Some(model), ..Default::default() };
    let (bpp_direct, psnr_direct) = rate_and_psnr(&cloud, &direct);
    let (bpp_mixed, psnr_mixed) = rate_and_psnr(&cloud, &mixed);
    let detail = format!("direct {bpp_direct} @ {psnr_direct}, mixed {bpp_mixed} @ {psnr_mixed}");
    assert!(bpp_direct < bpp_mixed && bpp_mixed < bpp_direct * 1.02, "{detail}");
    assert!((psnr_mixed - psnr_direct).abs() < 0.1, "{detail}");
}

#[test]
fn the_learned_quantisation_is_the_files_and_steers_the_rate() {
    use pct::container::LearnedQuant;
    let cloud = sample();
    let model = Arc::new(learned::embedded_for_code_len(9).unwrap().load().unwrap());
    // Every voxel of 8 or more points learned, so only the quantisation differs.
    let base =
        EncodeOptions { step: 0.2, learned: Some(model), rd_lambda: 1e6, intensity: false, ..Default::default() };
    let fine = LearnedQuant { centre_log2: -1, log_scale_bits: 4, quat_bits: 7, code_bits: 5 };
    let coarse = LearnedQuant { centre_log2: 0, log_scale_bits: 1, quat_bits: 4, code_bits: 0 };
    let mut sizes = Vec::new();
    for q in [fine, coarse] {
        let bytes = encode(&cloud, &EncodeOptions { learned_quant: Some(q), ..base.clone() }).unwrap();
        let d = decode(&bytes, &DecodeOptions::default()).unwrap();
        assert_eq!(d.header.learned_quant, Some(q));
        assert!(d.modes[1] > 0);
        assert_eq!(d.cloud.len(), cloud.len());
        sizes.push(bytes.len());
    }
    assert!(sizes[1] * 10 < sizes[0] * 8, "coarser steps, fewer bytes: {sizes:?}");
}

#[test]
fn untrained_encoding_uses_no_learned_voxel_and_no_refinement_filter() {
    let cloud = sample();
    let parse = |b: &[u8]| {
        let c = pct::container::parse(b, &Budget::new(Limits::default())).unwrap();
        (c.header.model_hash, c.refine)
    };
    // Merged, so that filter 3 also writes a density table (spec §10.3) where it is named.
    let trained = EncodeOptions { merge_duplicates: true, refine: Some(3), ..learned_opts(shipped(), 1) };
    let with = encode(&cloud, &trained).unwrap();
    assert_eq!(parse(&with), (shipped().hash(), Some(3)));
    let without = encode(&cloud, &EncodeOptions { trained: false, ..trained.clone() }).unwrap();
    assert_eq!(parse(&without), ([0; 32], None));
    // What `trained: false` leaves is a file coded with neither asked for.
    let plain = EncodeOptions { learned: None, refine: None, context_priors: false, ..trained };
    assert_eq!(without, encode(&cloud, &plain).unwrap());
}
