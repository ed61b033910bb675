//! `pct-train`: trains a learned-transform model on KITTI sweeps and writes a `.pctm` model file
//! (the best one on the validation sweeps). `--eval MODEL` evaluates an existing file instead.

use clap::Parser;
use pct::learned::format::{Aggregation, DecoderKind, ModelConfig};
use pct::learned::{hash_hex, Model};
use pct_learned::data::{sweep_files, validation_sets};
use pct_learned::eval::ValQuant;
use pct_learned::model::NoiseWidths;
use pct_learned::train::{evaluate_sets, report_line, train, TrainOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "pct-train", about = "Train (or evaluate) a PCT learned-transform model")]
struct Args {
    /// Directory of KITTI .bin training sweeps.
    #[arg(long)]
    train: Option<PathBuf>,
    /// Directory of KITTI .bin validation sweeps.
    #[arg(long)]
    val: PathBuf,
    /// Code length l.
    #[arg(long, default_value_t = 18)]
    code_len: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Wall-clock training budget in minutes.
    #[arg(long, default_value_t = 12.0)]
    minutes: f64,
    /// Step budget (makes the learning-rate schedule, and so the run, reproducible).
    #[arg(long)]
    steps: Option<u64>,
    /// Output model file (the best on --val); checkpoints go beside it (.ckpt, .ckpt.optim, .ckpt.state).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Evaluate this model file on --val instead of training.
    #[arg(long)]
    eval: Option<PathBuf>,
    /// GIN width (h and g).
    #[arg(long, default_value_t = 32)]
    hidden: usize,
    /// Normalization-network width.
    #[arg(long, default_value_t = 32)]
    norm_hidden: usize,
    /// FC decoder hidden widths (FoldingNet uses the first).
    #[arg(long, value_delimiter = ',', default_value = "256,512")]
    dec_hidden: Vec<usize>,
    /// Points the decoder emits (voxels are split to at most this many).
    #[arg(long, default_value_t = 128)]
    decoder_points: usize,
    /// Single K = 1 graph instead of the inception K set {1, 4, 8, 16}.
    #[arg(long)]
    no_inception: bool,
    /// Max instead of mean aggregation.
    #[arg(long)]
    max_agg: bool,
    /// No normalization networks (centring only).
    #[arg(long)]
    no_norm: bool,
    /// FoldingNet decoder instead of fully connected.
    #[arg(long)]
    folding: bool,
    /// Voxel size in metres, x,y,z.
    #[arg(long, value_delimiter = ',', default_value = "1,1,10")]
    voxel: Vec<f64>,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Padded points per batch.
    #[arg(long, default_value_t = 8192)]
    batch_points: usize,
    /// Use only the first N training sweeps.
    #[arg(long, default_value_t = usize::MAX)]
    max_train_sweeps: usize,
    /// Validation sweeps used during training (the first N of --val); --eval uses all.
    #[arg(long, default_value_t = 2)]
    val_sweeps: usize,
    /// Validate (and keep the best model) every N steps.
    #[arg(long, default_value_t = 200)]
    val_every: u64,
    /// Skip training pieces with fewer points.
    #[arg(long, default_value_t = 8)]
    min_points: usize,
    /// Disable augmentation (rotation about z, mirror).
    #[arg(long)]
    no_augment: bool,
    /// Continue from the checkpoint beside --out.
    #[arg(long)]
    resume: bool,
    /// Start from this model file's weights (same configuration as the command line); Adam starts
    /// fresh. A checkpoint taken up with --resume wins over it.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Training only: add uniform noise in [-W/2, W/2] to every code component before the decoder
    /// (the additive-noise proxy for quantising the code with step W). 0 = off.
    #[arg(long, default_value_t = 0.0)]
    code_noise: f32,
    /// Training only: also jitter the decoder's log scale (uniform +-1/8) and quaternion x, y, z
    /// (+-1/16, then renormalised): the codec's steps 1/4 and 1/8.
    #[arg(long)]
    norm_noise: bool,
    /// Quantise the decoder's inputs in validation and --eval, as the codec does: steps
    /// CODE,LOG_SCALE,QUAT,CENTRE (e.g. 0.5,0.25,0.125,0.1, the codec at 20 cm); 0 = unquantised.
    #[arg(long, value_delimiter = ',')]
    val_quant: Option<Vec<f32>>,
    /// Weight (m^2 per bit) of a code-rate proxy in the loss: per piece, sum over code components
    /// of 0.5 log2(1 + (c / W)^2) bits, W = --code-noise (needed). The codec's rate-distortion
    /// trade-off at precision s corresponds to about 0.231 s^2. 0 = off.
    #[arg(long, default_value_t = 0.0)]
    rate_weight: f64,
    /// With --rate-weight, also price the normalisation (log-scales and quaternions) in the rate
    /// proxy, as Gaussians of the batch's spread at the codec's steps (1/4, 1/8), at this fraction
    /// of the rate weight (0 = off).
    #[arg(long, default_value_t = 0.0)]
    norm_rate: f64,
    /// Training backend: flex (CPU, the default), wgpu or cuda (GPU; need the cargo feature of
    /// that name). Validation runs on the CPU's lean path either way.
    #[arg(long, default_value = "flex")]
    device: pct_learned::train::Backend,
    /// Train and validate (and --eval) on merged sweeps, as `pct-enc --merge-duplicates` codes
    /// them: every sweep once per step S, reduced to one point per occupied S-metre cell (at the
    /// cells' means) and cut into the codec's voxels at S (each axis round(voxel / S) * S). A
    /// model used with merging only sees such voxels. E.g. 0.15,0.2,0.3; unset = raw sweeps.
    #[arg(long, value_delimiter = ',')]
    merge_steps: Vec<f64>,
}

fn run(a: Args) -> Result<(), String> {
    if a.voxel.len() != 3 || a.dec_hidden.len() != 2 {
        return Err("--voxel needs x,y,z and --dec-hidden two widths".into());
    }
    let voxel = [a.voxel[0], a.voxel[1], a.voxel[2]];
    let val_quant = match &a.val_quant {
        None => None,
        Some(v) if v.len() == 4 && v.iter().all(|s| s.is_finite() && *s >= 0.0) => {
            Some(ValQuant { code: v[0], log_scale: v[1], quat: v[2], centre: v[3] })
        }
        Some(_) => return Err("--val-quant needs four steps CODE,LOG_SCALE,QUAT,CENTRE (>= 0)".into()),
    };
    if !(a.code_noise.is_finite() && a.code_noise >= 0.0) {
        return Err("--code-noise needs a width >= 0".into());
    }
    if !(a.rate_weight.is_finite() && a.rate_weight >= 0.0) || (a.rate_weight > 0.0 && a.code_noise == 0.0) {
        return Err("--rate-weight needs a weight >= 0, and --code-noise W > 0 when on".into());
    }
    if let Some(s) = a.merge_steps.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(format!("--merge-steps needs positive steps in metres, not {s}"));
    }
    if let Some(path) = &a.eval {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let model = Model::from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        let files = sweep_files(&a.val)?;
        // Merged copies of the sweeps go to a scratch directory, removed afterwards.
        let scratch = std::env::temp_dir().join(format!("pct-train-eval-merged-{}", std::process::id()));
        let sets = validation_sets(&files, voxel, &a.merge_steps, &scratch);
        let r = sets.and_then(|sets| evaluate_sets(&model, &sets, val_quant));
        if !a.merge_steps.is_empty() {
            std::fs::remove_dir_all(&scratch).ok();
        }
        println!("{} (sha256 {}): {}", path.display(), hash_hex(&model.hash()), report_line(&r?));
        return Ok(());
    }
    let (Some(train_dir), Some(out)) = (a.train, a.out) else {
        return Err("training needs --train and --out (or use --eval MODEL)".into());
    };
    let config = ModelConfig {
        code_len: a.code_len,
        hidden: a.hidden,
        layers: 3,
        norm_hidden: if a.no_norm { 0 } else { a.norm_hidden },
        dec_hidden: [a.dec_hidden[0], a.dec_hidden[1]],
        decoder_points: a.decoder_points,
        k_set: if a.no_inception { vec![1] } else { vec![1, 4, 8, 16] },
        aggregation: if a.max_agg { Aggregation::Max } else { Aggregation::Mean },
        normalization: !a.no_norm,
        decoder: if a.folding { DecoderKind::FoldingNet } else { DecoderKind::FullyConnected },
        count_input: true,
    };
    let opts = TrainOptions {
        train: train_dir,
        val: a.val,
        config,
        seed: a.seed,
        minutes: a.minutes,
        steps: a.steps,
        out,
        lr: a.lr,
        batch_points: a.batch_points,
        max_train_sweeps: a.max_train_sweeps,
        val_sweeps: a.val_sweeps,
        val_every: a.val_every.max(1),
        min_points: a.min_points,
        voxel,
        augment: !a.no_augment,
        resume: a.resume,
        init: a.init,
        noise: NoiseWidths {
            code: a.code_noise,
            log_scale: if a.norm_noise { 0.25 } else { 0.0 },
            quat: if a.norm_noise { 1.0 / 8.0 } else { 0.0 },
        },
        val_quant,
        rate_weight: a.rate_weight,
        norm_rate: a.norm_rate,
        backend: a.device,
        merge_steps: a.merge_steps,
    };
    let r = train(&opts)?;
    println!("best: {}", report_line(&r));
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pct-train: {e}");
            ExitCode::FAILURE
        }
    }
}
