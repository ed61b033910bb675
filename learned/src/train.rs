//! The training loop of `pct-train`: Adam on the symmetric Chamfer distance, seeded batches and
//! augmentation, validation through the lean path, checkpoints and resume.

use crate::data::{load_training, sweep_files, validation_sets, Piece, ValSet};
use crate::eval::{evaluate_quantised, EvalResult, ValQuant};
use crate::model::{chamfer, HostBatch, NoiseWidths, PctModel};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor};
use pct::learned::format::{self, ModelConfig, ModelFile};
use pct::learned::{hash_hex, Model, SplitMix64};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Everything `pct-train` was asked to do.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub train: PathBuf,
    pub val: PathBuf,
    pub config: ModelConfig,
    pub seed: u64,
    /// Wall-clock budget; the run stops at whichever of `minutes` and `steps` comes first.
    pub minutes: f64,
    /// Step budget; with it the learning-rate schedule follows steps, so the run is reproducible.
    pub steps: Option<u64>,
    pub out: PathBuf,
    pub lr: f64,
    /// Padded points per batch (voxels x padded size).
    pub batch_points: usize,
    pub max_train_sweeps: usize,
    pub val_sweeps: usize,
    pub val_every: u64,
    pub min_points: usize,
    pub voxel: [f64; 3],
    pub augment: bool,
    pub resume: bool,
    /// Start from this model file's weights (its configuration must equal `config`); Adam
    /// state starts fresh. Ignored when resuming from a checkpoint.
    pub init: Option<PathBuf>,
    /// Training-only uniform noise on the decoder's inputs (quantisation proxy); zero = off.
    pub noise: NoiseWidths,
    /// Quantise the decoder's inputs in validation (and so in the choice of the best model).
    pub val_quant: Option<ValQuant>,
    /// Weight (m^2 per bit) of a rate proxy added to the loss: per piece, the sum over code
    /// components of 0.5 log2(1 + (c / w)^2) bits with w the code-noise width, against the
    /// point-weighted Chamfer sum (the codec's J = D + lambda R with D = n CD / 2 gives
    /// 2 lambda = 0.231 step^2). 0 = off; needs `noise.code > 0`.
    pub rate_weight: f64,
    /// Also price the normalisation in the rate proxy, at this fraction of `rate_weight` (0 =
    /// off): per batch, each log-scale and quaternion (x, y, z, sign-canonicalised) component as
    /// a Gaussian of the batch's variance quantised with the codec's step (1/4, 1/8): 0.5 log2(2
    /// pi e (var + w^2/12) / w^2) bits a piece.
    pub norm_rate: f64,
    /// Where the training runs (validation always uses the lean CPU path).
    pub backend: Backend,
    /// Train and validate on merged sweeps (`pct-enc --merge-duplicates`): every training and
    /// validation sweep once per step, merged at that step and cut with the codec's voxel at it
    /// (`crate::data::sweep_copies`). Empty = the raw sweeps (the behaviour before merging).
    /// Merged validation copies are written beside `out` (`.val-merged/`).
    pub merge_steps: Vec<f64>,
}

/// The bits of coding each column of `x` (`[b, k]`) quantised with step `w`, as a Gaussian of
/// the column's variance over the batch: `b` × 0.5 log2(2 pi e (var + w^2 / 12) / w^2) each.
fn gaussian_bits(x: Tensor<2>, w: f32) -> Tensor<1> {
    let b = x.dims()[0] as f32;
    let mean = x.clone().mean_dim(0);
    let var = (x - mean).powi_scalar(2).mean_dim(0);
    let ratio =
        var.add_scalar(w * w / 12.0).div_scalar(w * w).mul_scalar(2.0 * std::f32::consts::PI * std::f32::consts::E);
    ratio.log().sum().mul_scalar(0.5 * b / std::f32::consts::LN_2)
}

/// Salt of the per-step noise generator (distinct from the batch and augmentation streams).
const NOISE_SALT: u64 = 0x4E4F_4953_455F_5043;

/// The noise generator of one step: a function of the seed and the step only, so a resumed run
/// draws the same noise, and runs without noise draw nothing from it.
fn noise_rng(seed: u64, step: u64) -> SplitMix64 {
    let mut mix = SplitMix64(seed ^ NOISE_SALT ^ step.wrapping_mul(0xA24B_AED4_963E_E407));
    SplitMix64(mix.next_u64())
}

/// Mutable run state saved with each checkpoint.
#[derive(Debug, Clone, Default)]
struct RunState {
    step: u64,
    epoch: u64,
    /// Position within the current epoch's batch list.
    batch_in_epoch: usize,
    elapsed_s: f64,
    rng: u64,
    best_val_cd: f64,
}

impl RunState {
    fn to_text(&self) -> String {
        format!(
            "step={}\nepoch={}\nbatch_in_epoch={}\nelapsed_s={}\nrng={}\nbest_val_cd={}\n",
            self.step, self.epoch, self.batch_in_epoch, self.elapsed_s, self.rng, self.best_val_cd
        )
    }
    fn from_text(s: &str) -> Result<RunState, String> {
        let mut st = RunState::default();
        for line in s.lines() {
            let Some((k, v)) = line.split_once('=') else { continue };
            let bad = |e: String| format!("checkpoint state {k}: {e}");
            match k {
                "step" => st.step = v.parse().map_err(|e| bad(format!("{e}")))?,
                "epoch" => st.epoch = v.parse().map_err(|e| bad(format!("{e}")))?,
                "batch_in_epoch" => st.batch_in_epoch = v.parse().map_err(|e| bad(format!("{e}")))?,
                "elapsed_s" => st.elapsed_s = v.parse().map_err(|e| bad(format!("{e}")))?,
                "rng" => st.rng = v.parse().map_err(|e| bad(format!("{e}")))?,
                "best_val_cd" => st.best_val_cd = v.parse().map_err(|e| bad(format!("{e}")))?,
                _ => {}
            }
        }
        Ok(st)
    }
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let tmp = sibling(path, ".tmp");
    std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

/// The batches of one epoch: pieces shuffled, grouped by size (buckets of 8 points) so padding
/// stays small, cut into batches of about `batch_points` padded points, batch order shuffled.
pub(crate) fn epoch_batches(pieces: &[Piece], batch_points: usize, rng: &mut SplitMix64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..pieces.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    order.sort_by_key(|&i| pieces[i].points.len().div_ceil(8)); // stable: random within a bucket
    let mut batches = Vec::new();
    let mut cur: Vec<usize> = Vec::new();
    let mut cur_bucket = usize::MAX;
    for i in order {
        let bucket = pieces[i].points.len().div_ceil(8);
        let np = bucket * 8;
        if !cur.is_empty() && (bucket != cur_bucket || (cur.len() + 1) * np > batch_points) {
            batches.push(std::mem::take(&mut cur));
        }
        cur_bucket = bucket;
        cur.push(i);
    }
    if !cur.is_empty() {
        batches.push(cur);
    }
    for i in (1..batches.len()).rev() {
        batches.swap(i, rng.below(i + 1));
    }
    batches
}

/// Random rotation about z and random mirror of x: isometries, so the kNN graph still holds.
pub(crate) fn augment(points: &[[f32; 3]], rng: &mut SplitMix64) -> Vec<[f32; 3]> {
    let theta = rng.next_f32() * std::f32::consts::TAU;
    let flip = if rng.next_u64() & 1 == 1 { -1.0 } else { 1.0 };
    let (s, c) = theta.sin_cos();
    points.iter().map(|p| [flip * (c * p[0] - s * p[1]), s * p[0] + c * p[1], p[2]]).collect()
}

/// Evaluates `model` on every validation set and pools the results as if all their sweeps were
/// one set: per-sweep averages weighted by sweeps, per-piece ones by pieces, the ratio by points.
/// A single set (no merge steps) is returned exactly as `evaluate_quantised` gives it.
pub fn evaluate_sets(model: &Model, sets: &[ValSet], quant: Option<ValQuant>) -> Result<EvalResult, String> {
    if let [set] = sets {
        return evaluate_quantised(model, &set.files, set.voxel, quant);
    }
    let mut all = EvalResult::default();
    let mut code_numbers = 0f64;
    for set in sets {
        let r = evaluate_quantised(model, &set.files, set.voxel, quant)?;
        let (s, p) = (r.sweeps as f64, r.pieces as f64);
        all.mse_orig_to_rec += s * r.mse_orig_to_rec;
        all.mse_rec_to_orig += s * r.mse_rec_to_orig;
        all.hausdorff += s * r.hausdorff;
        all.d1_psnr += s * r.d1_psnr;
        all.encode_s += s * r.encode_s;
        all.decode_s += s * r.decode_s;
        all.piece_cd += p * r.piece_cd;
        all.piece_mse += p * r.piece_mse;
        code_numbers += r.ratio * 3.0 * r.points as f64;
        all.sweeps += r.sweeps;
        all.points += r.points;
        all.pieces += r.pieces;
    }
    all.average(code_numbers);
    Ok(all)
}

/// Exports the current weights and evaluates them with the lean path.
fn validate(
    model: &PctModel,
    config: &ModelConfig,
    sets: &[ValSet],
    quant: Option<ValQuant>,
) -> Result<(Vec<u8>, EvalResult), String> {
    let file = model.to_file(config)?;
    let bytes = format::write(&file).map_err(|e| e.to_string())?;
    let lean = Model::from_bytes(&bytes).map_err(|e| e.to_string())?;
    let r = evaluate_sets(&lean, sets, quant)?;
    Ok((bytes, r))
}

pub fn report_line(r: &EvalResult) -> String {
    format!(
        "whole-sweep CD {:.4e} m^2 (orig->rec MSE {:.4e}, rec->orig {:.4e}), per-piece CD {:.4e} MSE {:.4e}, D1 PSNR {:.2} dB, Hausdorff {:.3} m, ratio {:.2}%, {} pieces / {} sweeps, lean encode {:.3} s + decode {:.3} s per sweep",
        r.chamfer(),
        r.mse_orig_to_rec,
        r.mse_rec_to_orig,
        r.piece_cd,
        r.piece_mse,
        r.d1_psnr,
        r.hausdorff,
        100.0 * r.ratio,
        r.pieces,
        r.sweeps,
        r.encode_s,
        r.decode_s
    )
}

/// Where training runs: burn's flex CPU backend, or a GPU backend compiled in by a cargo feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    #[default]
    Flex,
    Wgpu,
    Cuda,
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" | "cpu" => Ok(Backend::Flex),
            "wgpu" => Ok(Backend::Wgpu),
            "cuda" => Ok(Backend::Cuda),
            _ => Err(format!("unknown device {s:?} (flex, wgpu or cuda)")),
        }
    }
}

impl Backend {
    /// The autodiff device, or why this build cannot make it.
    pub fn device(self) -> Result<Device, String> {
        let missing = |f: &str| {
            format!("this pct-train was built without the `{f}` feature (cargo build --release -p pct-learned --features {f})")
        };
        match self {
            Backend::Flex => Ok(Device::flex().autodiff()),
            #[cfg(feature = "wgpu")]
            Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice).autodiff()),
            #[cfg(not(feature = "wgpu"))]
            Backend::Wgpu => Err(missing("wgpu")),
            #[cfg(feature = "cuda")]
            Backend::Cuda => Ok(Device::cuda(0).autodiff()),
            #[cfg(not(feature = "cuda"))]
            Backend::Cuda => Err(missing("cuda")),
        }
    }
}

/// Runs training; returns the final validation result of the best model written to `out`.
pub fn train(opts: &TrainOptions) -> Result<EvalResult, String> {
    let device = opts.backend.device()?;
    let config = &opts.config;
    let t_load = Instant::now();
    let pieces = load_training(
        &opts.train,
        opts.max_train_sweeps,
        opts.voxel,
        config.decoder_points,
        opts.min_points,
        config.k_max(),
        &opts.merge_steps,
    )?;
    let train_points: usize = pieces.iter().map(|p| p.points.len()).sum();
    eprintln!(
        "loaded {} training pieces ({} points) from {} in {:.1} s",
        pieces.len(),
        train_points,
        opts.train.display(),
        t_load.elapsed().as_secs_f64()
    );
    if pieces.is_empty() {
        return Err("no training pieces".into());
    }
    let val_files: Vec<PathBuf> = sweep_files(&opts.val)?.into_iter().take(opts.val_sweeps.max(1)).collect();
    let val_sets = validation_sets(&val_files, opts.voxel, &opts.merge_steps, &sibling(&opts.out, ".val-merged"))?;
    if !opts.merge_steps.is_empty() {
        eprintln!(
            "merge steps {:?}: training and validating on merged sweeps (voxels {:?}); merged validation copies in {}",
            opts.merge_steps,
            val_sets.iter().map(|s| s.voxel).collect::<Vec<_>>(),
            sibling(&opts.out, ".val-merged").display()
        );
    }

    let ckpt = sibling(&opts.out, ".ckpt");
    let ckpt_optim = sibling(&opts.out, ".ckpt.optim");
    let ckpt_state = sibling(&opts.out, ".ckpt.state");
    let mut optim = AdamConfig::new().init();
    let (file, mut st) = if opts.resume && ckpt.exists() {
        let bytes = std::fs::read(&ckpt).map_err(|e| format!("{}: {e}", ckpt.display()))?;
        let file = format::parse(&bytes).map_err(|e| format!("{}: {e}", ckpt.display()))?;
        if &file.config != config {
            return Err(format!("{}: checkpoint configuration differs from the command line", ckpt.display()));
        }
        let text = std::fs::read_to_string(&ckpt_state).map_err(|e| format!("{}: {e}", ckpt_state.display()))?;
        let st = RunState::from_text(&text)?;
        if ckpt_optim.exists() {
            optim = optim.load(&ckpt_optim).map_err(|e| format!("{}: {e:?}", ckpt_optim.display()))?;
        }
        eprintln!("resumed from {} at step {} ({:.1} min)", ckpt.display(), st.step, st.elapsed_s / 60.0);
        (file, st)
    } else {
        let st = RunState { rng: opts.seed ^ 0x5043_545f_5452_4149, best_val_cd: f64::INFINITY, ..Default::default() };
        let file = match &opts.init {
            Some(path) => {
                let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
                let file = format::parse(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
                if &file.config != config {
                    return Err(format!(
                        "{}: model configuration {:?} differs from the command line's {:?}",
                        path.display(),
                        file.config,
                        config
                    ));
                }
                eprintln!(
                    "initialised from {} (sha256 {})",
                    path.display(),
                    hash_hex(&pct::learned::model_hash(&bytes))
                );
                file
            }
            None => ModelFile::random(config.clone(), opts.seed),
        };
        (file, st)
    };
    let mut model = PctModel::from_file(&file, &device);
    if opts.init.is_some() && st.step == 0 {
        // The starting point, for comparison only (it does not compete for the output file).
        let (_, r) = validate(&model, config, &val_sets, opts.val_quant)?;
        eprintln!("val step 0 (initial weights): {}", report_line(&r));
    }
    let mut rng = SplitMix64(st.rng);
    // The epoch's batch list is regenerated from the RNG state at the epoch's start, which is
    // saved in the checkpoint, so a resumed run continues with the same batches.
    let mut epoch_rng_start = st.rng;
    let mut batches = epoch_batches(&pieces, opts.batch_points, &mut rng);
    let budget_s = opts.minutes * 60.0;
    let started = Instant::now();
    let base_elapsed = st.elapsed_s;
    let mut window = (0f64, 0f64, 0usize, 0usize); // loss sum, mse sum, steps, pieces
    let mut window_rate = 0f64; // rate proxy, bits per piece, summed over the window's steps
    let mut last_print = Instant::now();
    let mut best_result: Option<EvalResult> = None;

    let save_checkpoint =
        |model: &PctModel, optim: &burn::optim::ModuleOptimizer, st: &RunState| -> Result<(), String> {
            let bytes = format::write(&model.to_file(config)?).map_err(|e| e.to_string())?;
            write_atomic(&ckpt, &bytes)?;
            optim.save(&ckpt_optim).map_err(|e| format!("{}: {e:?}", ckpt_optim.display()))?;
            write_atomic(&ckpt_state, st.to_text().as_bytes())
        };

    loop {
        st.elapsed_s = base_elapsed + started.elapsed().as_secs_f64();
        let out_of_time = st.elapsed_s >= budget_s;
        let out_of_steps = opts.steps.is_some_and(|s| st.step >= s);
        let validate_now = st.step > 0 && (st.step % opts.val_every == 0 || out_of_time || out_of_steps);
        if validate_now {
            let (bytes, r) = validate(&model, config, &val_sets, opts.val_quant)?;
            let better = r.chamfer() < st.best_val_cd;
            eprintln!("val step {}: {}{}", st.step, report_line(&r), if better { " (best)" } else { "" });
            if better {
                st.best_val_cd = r.chamfer();
                write_atomic(&opts.out, &bytes)?;
                eprintln!("wrote {} (sha256 {})", opts.out.display(), hash_hex(&pct::learned::model_hash(&bytes)));
                best_result = Some(r);
            }
            st.rng = epoch_rng_start;
            save_checkpoint(&model, &optim, &st)?;
        }
        if out_of_time || out_of_steps {
            break;
        }
        if st.batch_in_epoch >= batches.len() {
            st.epoch += 1;
            st.batch_in_epoch = 0;
            epoch_rng_start = rng.0;
            batches = epoch_batches(&pieces, opts.batch_points, &mut rng);
        }
        let members = &batches[st.batch_in_epoch];
        // Augmentation draws from a per-step generator, so it does not depend on where a
        // resumed run picked up.
        let mut aug_rng = SplitMix64(opts.seed.wrapping_mul(0x9E37_79B9).wrapping_add(st.step));
        let augmented: Vec<Vec<[f32; 3]>> = members
            .iter()
            .map(|&i| if opts.augment { augment(&pieces[i].points, &mut aug_rng) } else { pieces[i].points.clone() })
            .collect();
        let views: Vec<(&[[f32; 3]], &pct::learned::graph::Graph)> =
            members.iter().zip(&augmented).map(|(&i, pts)| (pts.as_slice(), &pieces[i].graph)).collect();
        let batch = HostBatch::new(&views, config.k_max());
        let total: usize = batch.counts.iter().sum();
        let noise =
            (!opts.noise.is_off()).then(|| opts.noise.draw(batch.b, config, &mut noise_rng(opts.seed, st.step)));
        let fwd = model.forward_noisy(config, &batch, &device, noise.as_ref());
        let (cd_sum, mse_sum) = chamfer(&batch, fwd.recon, &device);
        let (loss, rate_value) = if opts.rate_weight > 0.0 {
            let w = opts.noise.code;
            let c = fwd.code.div_scalar(w);
            let mut bits = (c.clone() * c).add_scalar(1.0).log().sum().mul_scalar(0.5 / std::f32::consts::LN_2);
            if opts.norm_rate > 0.0 && config.normalization {
                let q = fwd.quat.clone();
                let xyz = q.clone().narrow(1, 1, 3) * q.narrow(1, 0, 1).sign();
                let norm_bits = gaussian_bits(fwd.scale.clone().log(), 0.25) + gaussian_bits(xyz, 0.125);
                bits = bits + norm_bits.mul_scalar(opts.norm_rate as f32);
            }
            let rate_value: f32 = bits.clone().into_scalar();
            let loss = (cd_sum + bits.mul_scalar(opts.rate_weight as f32)).div_scalar(total as f32);
            (loss, rate_value as f64 / batch.b as f64)
        } else {
            (cd_sum.div_scalar(total as f32), 0.0)
        };
        let loss_value: f32 = loss.clone().into_scalar();
        let mse_value: f32 = mse_sum.into_scalar::<f32>() / total as f32;
        let grads = loss.backward();
        let grads = GradientsParams::from_grads(grads, &model);
        let frac = match opts.steps {
            Some(s) => st.step as f64 / s.max(1) as f64,
            None => st.elapsed_s / budget_s.max(1.0),
        };
        // Cosine decay to 10% of the base rate over the budget.
        let lr = opts.lr * (0.1 + 0.45 * (1.0 + (std::f64::consts::PI * frac.min(1.0)).cos()));
        model = optim.step(lr, model, grads);
        st.step += 1;
        st.batch_in_epoch += 1;
        window.0 += loss_value as f64;
        window.1 += mse_value as f64;
        window.2 += 1;
        window.3 += members.len();
        window_rate += rate_value;
        if last_print.elapsed().as_secs_f64() >= 20.0 {
            let secs = last_print.elapsed().as_secs_f64();
            eprintln!(
                "step {} epoch {} ({}/{}) loss {:.4e} m^2 (orig->rec {:.4e}{}) lr {:.2e} {:.2} s/step {:.0} pieces/s elapsed {:.1}/{:.1} min",
                st.step,
                st.epoch,
                st.batch_in_epoch,
                batches.len(),
                window.0 / window.2 as f64,
                window.1 / window.2 as f64,
                if opts.rate_weight > 0.0 {
                    format!(", rate proxy {:.1} bits/piece", window_rate / window.2 as f64)
                } else {
                    String::new()
                },
                lr,
                secs / window.2 as f64,
                window.3 as f64 / secs,
                st.elapsed_s / 60.0,
                opts.minutes
            );
            window = (0.0, 0.0, 0, 0);
            window_rate = 0.0;
            last_print = Instant::now();
        }
    }
    best_result.ok_or_else(|| "no validation ran (zero steps?)".to_string())
}

#[cfg(test)]
mod backend_tests {
    use super::Backend;

    #[test]
    fn devices_parse_and_missing_features_are_named() {
        assert_eq!("flex".parse::<Backend>(), Ok(Backend::Flex));
        assert_eq!("cuda".parse::<Backend>(), Ok(Backend::Cuda));
        assert!("tpu".parse::<Backend>().unwrap_err().contains("tpu"));
        assert!(Backend::Flex.device().is_ok());
        #[cfg(not(feature = "wgpu"))]
        assert!(Backend::Wgpu.device().unwrap_err().contains("--features wgpu"));
        #[cfg(not(feature = "cuda"))]
        assert!(Backend::Cuda.device().unwrap_err().contains("--features cuda"));
    }
}

#[cfg(test)]
mod rate_tests {
    use super::gaussian_bits;
    use burn::tensor::{Tensor, TensorData};

    fn column(values: &[f32]) -> Tensor<2> {
        let device = super::Backend::Flex.device().expect("flex");
        Tensor::from_data(TensorData::new(values.to_vec(), [values.len(), 1]), &device)
    }

    #[test]
    fn gaussian_bits_price_the_spread_at_the_step() {
        let bits = |values: &[f32], w: f32| gaussian_bits(column(values), w).into_scalar::<f32>();
        // No spread: the floor, 0.5 log2(2 pi e / 12) a value; a mean offset costs nothing.
        let floor = 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E / 12.0).log2();
        assert!((bits(&[3.0; 8], 0.25) - 8.0 * floor).abs() < 1e-3);
        // Values ±1 (variance 1) at step 1/4: 0.5 log2(2 pi e (1 + 1/192) 16) each.
        let want = 8.0 * 0.5 * (2.0 * std::f32::consts::PI * std::f32::consts::E * (1.0 + 1.0 / 192.0) * 16.0).log2();
        let spread = [1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0];
        assert!((bits(&spread, 0.25) - want).abs() < 1e-3, "{} vs {want}", bits(&spread, 0.25));
        // Twice the spread costs about one bit more a value (less the w^2/12 term); a step twice
        // as fine, as much.
        let wide = spread.map(|v| 2.0 * v);
        assert!((bits(&wide, 0.25) - bits(&spread, 0.25) - 8.0).abs() < 0.05);
        assert!((bits(&spread, 0.125) - bits(&spread, 0.25) - 8.0).abs() < 0.05);
    }
}
