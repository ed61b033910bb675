//! `pct-train`: trains a learned-transform model on KITTI sweeps and writes a `.pctm` model file
//! (the best one on the validation sweeps). `--eval MODEL` evaluates an existing file instead.

use clap::Parser;
use pct::learned::format::{Aggregation, DecoderKind, ModelConfig};
use pct::learned::{hash_hex, Model};
use pct_learned::data::sweep_files;
use pct_learned::eval::evaluate;
use pct_learned::train::{report_line, train, TrainOptions};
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
}

fn run(a: Args) -> Result<(), String> {
    if a.voxel.len() != 3 || a.dec_hidden.len() != 2 {
        return Err("--voxel needs x,y,z and --dec-hidden two widths".into());
    }
    let voxel = [a.voxel[0], a.voxel[1], a.voxel[2]];
    if let Some(path) = &a.eval {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let model = Model::from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        let files = sweep_files(&a.val)?;
        let r = evaluate(&model, &files, voxel)?;
        println!("{} (sha256 {}): {}", path.display(), hash_hex(&model.hash()), report_line(&r));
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
