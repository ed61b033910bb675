//! `pct-paper`: the paper's experiments (issue 17). `table1` trains the seven Table 1 rows at
//! l = 18 under one budget and several seeds and writes `table1.csv` / `table1.md`; `fig4`
//! trains PCT-GIN, PointNet and DGCNN at l = 9, 18, 36, 72, runs G-Random, V-Random and
//! V-Kmeans at the same number of kept numbers, and writes `fig4.csv`
//! (`method,l,ratio,mse,mse_sd`). The protocol is `pct_learned::paper::protocol`'s.

use clap::{Parser, Subcommand};
use pct_learned::paper::baselines::{g_random, v_kmeans, v_random};
use pct_learned::paper::encoders::EncoderKind;
use pct_learned::paper::metrics::PieceMetrics;
use pct_learned::paper::protocol::{
    evaluate_net, load_sweeps, mean_sd, train_net, training_pieces, Budget, PaperSweep, BEST_ROW, DECODER_POINTS,
    PAPER_VOXEL, TABLE1_PAPER, TABLE1_ROWS,
};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(name = "pct-paper", about = "Reproduce the paper's Table 1 and Fig. 4")]
struct Args {
    #[command(subcommand)]
    what: What,
    /// Directory of KITTI .bin training sweeps.
    #[arg(long, global = true, default_value = "../shared/data/kitti/train")]
    train: PathBuf,
    /// Directory of KITTI .bin evaluation sweeps.
    #[arg(long, global = true, default_value = "../shared/data/kitti/val")]
    val: PathBuf,
    /// Use the first N training sweeps.
    #[arg(long, global = true, default_value_t = 82)]
    train_sweeps: usize,
    /// Evaluate on the first N evaluation sweeps.
    #[arg(long, global = true, default_value_t = 13)]
    val_sweeps: usize,
    /// Adam steps per training run (the same for every row and method).
    #[arg(long, global = true, default_value_t = 120)]
    steps: u64,
    /// Padded points per batch.
    #[arg(long, global = true, default_value_t = 2048)]
    batch_points: usize,
    #[arg(long, global = true, default_value_t = 1e-3)]
    lr: f64,
    /// Seeds: one training run (or random draw) per seed.
    #[arg(long, global = true, value_delimiter = ',', default_value = "1,2,3")]
    seeds: Vec<u64>,
    /// Output directory (table1.csv, table1.md, fig4.csv and the per-run logs).
    #[arg(long, global = true, default_value = "doc/paper")]
    out_dir: PathBuf,
}

#[derive(Subcommand, Debug)]
enum What {
    /// Table 1: the seven rows at l = 18.
    Table1 {
        /// Rows to run (1-7), all by default.
        #[arg(long, value_delimiter = ',')]
        rows: Vec<usize>,
        /// Train nothing: write table1.csv and table1-table.md from the runs already logged in
        /// table1-runs.csv (with this command's budget options, which must be the runs' own).
        #[arg(long)]
        from_runs: bool,
    },
    /// Fig. 4: MSE against compression ratio for the six methods.
    Fig4 {
        #[arg(long, value_delimiter = ',', default_value = "9,18,36,72")]
        code_lens: Vec<usize>,
        /// Learned methods to train (PCT-GIN, PointNet, DGCNN); the three baselines always run.
        #[arg(long, value_delimiter = ',', default_value = "PCT-GIN,PointNet,DGCNN")]
        learned: Vec<String>,
        /// Reuse Table 1's best-row runs (`table1-runs.csv` in --out-dir) for PCT-GIN at l = 18
        /// instead of training it again: the same protocol and budget.
        #[arg(long)]
        reuse_table1: bool,
        /// Also evaluate the shipped models `DIR/pct-gin-l{9,18,36,72}.pctm` with their own rule
        /// (1 x 1 x 10 m voxels split at 128 points), at their own ratios, into `fig4-shipped.csv`.
        #[arg(long)]
        shipped: Option<PathBuf>,
        /// Seeds of the random draws of G-Random, V-Random and V-Kmeans (cheap: no training).
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        baseline_seeds: Vec<u64>,
    },
    /// The ratio at l = 18 that one code per voxel gives, for several voxel sizes (how the
    /// voxel rule was chosen): per directory, mean, min and max over its sweeps.
    Voxels {
        /// Voxel sizes x,y,z separated by ':' (e.g. 1,1,10:2,2,10).
        #[arg(long, default_value = "1,1,10:2,2,10:2.5,2.5,10:3,3,10")]
        sizes: String,
    },
}

fn budget(a: &Args) -> Budget {
    Budget { steps: a.steps, batch_points: a.batch_points, lr: a.lr }
}

fn budget_text(a: &Args, train_pieces: usize) -> String {
    format!(
        "{} Adam steps of {} padded points (lr {:.0e}, cosine to 10 %), one thread, on {} pieces of the first {} `train` sweeps; evaluated on the first {} `val` sweeps",
        a.steps, a.batch_points, a.lr, train_pieces, a.train_sweeps, a.val_sweeps
    )
}

/// Appends one line to a log, creating it with `header` first.
fn append(path: &Path, header: &str, line: &str) -> Result<(), String> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if new {
        writeln!(f, "{header}").map_err(|e| format!("{}: {e}", path.display()))?;
    }
    writeln!(f, "{line}").map_err(|e| format!("{}: {e}", path.display()))
}

/// Writes `text` to `path` through a temporary file, so no partial output is left behind.
fn write_atomic(path: &Path, text: &str) -> Result<(), String> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

const RUNS_HEADER: &str = "row,seed,emd,cd,mean,variance,mse,sweep_mse,ratio,train_s,final_loss,params";

/// One row of `table1-runs.csv`.
struct Run {
    row: usize,
    metrics: [f64; 5],
    sweep_mse: f64,
    ratio: f64,
}

fn read_runs(path: &Path) -> Result<Vec<Run>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut runs = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| -> Result<f64, String> {
            f.get(k)
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| format!("{} line {}: field {} is not a number", path.display(), i + 1, k + 1))
        };
        runs.push(Run {
            row: num(0)? as usize,
            metrics: [num(2)?, num(3)?, num(4)?, num(5)?, num(6)?],
            sweep_mse: num(7)?,
            ratio: num(8)?,
        });
    }
    Ok(runs)
}

fn load(a: &Args) -> Result<(Vec<PaperSweep>, Vec<PaperSweep>), String> {
    let t = Instant::now();
    let train = load_sweeps(&a.train, a.train_sweeps)?;
    let val = load_sweeps(&a.val, a.val_sweeps)?;
    eprintln!("loaded {} train and {} val sweeps in {:.1} s", train.len(), val.len(), t.elapsed().as_secs_f64());
    Ok((train, val))
}

fn table1(a: &Args, rows: &[usize], from_runs: bool) -> Result<(), String> {
    let rows: Vec<usize> = if rows.is_empty() { (1..=7).collect() } else { rows.to_vec() };
    if let Some(r) = rows.iter().find(|r| !(1..=7).contains(*r)) {
        return Err(format!("--rows: Table 1 has rows 1-7, not {r}"));
    }
    let (train, val) = load(a)?;
    let runs_path = a.out_dir.join("table1-runs.csv");
    let n_pieces = training_pieces(&train, 8, 16).len();
    if from_runs {
        return write_table1(a, &read_runs(&runs_path)?, n_pieces);
    }
    // Seeds outside rows: an interrupted run still has every row at its first seeds.
    for &seed in &a.seeds {
        for &row in &rows {
            let sw = TABLE1_ROWS[row - 1];
            let config = sw.config(18);
            let pieces = training_pieces(&train, 8, config.k_max());
            let (net, stats) = train_net(EncoderKind::Gin, &config, &pieces, budget(a), seed)?;
            let t = Instant::now();
            let e = evaluate_net(&net, &config, &val, a.batch_points);
            let eval_s = t.elapsed().as_secs_f64();
            let (sweep_mse, _) = mean_sd(&e.sweep_mse);
            let m = e.piece.values();
            eprintln!(
                "row {row} ({}) seed {seed}: EMD {:.3e} CD {:.3e} Mean {:.3e} Var {:.3e} MSE {:.3e}, whole-sweep MSE {sweep_mse:.3e}, ratio {:.2} %, train {:.0} s, evaluation {eval_s:.0} s",
                sw.label(), m[0], m[1], m[2], m[3], m[4], 100.0 * e.ratio.value(), stats.seconds
            );
            let line = format!(
                "{row},{seed},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{sweep_mse:.6e},{:.6e},{:.1},{:.6e},{}",
                m[0],
                m[1],
                m[2],
                m[3],
                m[4],
                e.ratio.value(),
                stats.seconds,
                stats.final_loss,
                stats.params
            );
            append(&runs_path, RUNS_HEADER, &line)?;
        }
    }
    write_table1(a, &read_runs(&runs_path)?, n_pieces)
}

fn write_table1(a: &Args, runs: &[Run], train_pieces: usize) -> Result<(), String> {
    let budget = budget_text(a, train_pieces);
    let mut csv = String::from("row,encoder_decoder,");
    for n in PieceMetrics::NAMES {
        let _ = write!(csv, "paper_{},", n.to_lowercase());
    }
    for n in PieceMetrics::NAMES {
        let _ = write!(csv, "{0},{0}_sd,", n.to_lowercase());
    }
    csv.push_str("sweep_mse,sweep_mse_sd,ratio,budget,seeds\n");
    let mut md = String::from(
        "| row | encoder, decoder | EMD paper / ours | CD paper / ours | Mean paper / ours | Variance paper / ours | MSE paper / ours | whole-sweep MSE | seeds |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (r, sw) in TABLE1_ROWS.iter().enumerate() {
        let mine: Vec<&Run> = runs.iter().filter(|x| x.row == r + 1).collect();
        if mine.is_empty() {
            continue;
        }
        let _ = write!(csv, "{},{},", r + 1, sw.label());
        for p in TABLE1_PAPER[r] {
            let _ = write!(csv, "{p:.4e},");
        }
        let _ = write!(md, "| {} | {} |", r + 1, sw.label());
        for (k, paper) in TABLE1_PAPER[r].iter().enumerate() {
            let (m, sd) = mean_sd(&mine.iter().map(|x| x.metrics[k]).collect::<Vec<_>>());
            let _ = write!(csv, "{m:.4e},{sd:.2e},");
            let _ = write!(md, " {paper:.3e} / {m:.3e} ± {sd:.1e} |");
        }
        let (sm, ssd) = mean_sd(&mine.iter().map(|x| x.sweep_mse).collect::<Vec<_>>());
        let (ratio, _) = mean_sd(&mine.iter().map(|x| x.ratio).collect::<Vec<_>>());
        let _ = writeln!(csv, "{sm:.4e},{ssd:.2e},{ratio:.5},\"{budget}\",{}", mine.len());
        let _ = writeln!(md, " {sm:.3e} ± {ssd:.1e} | {} |", mine.len());
    }
    let seeds: Vec<String> = a.seeds.iter().map(|s| s.to_string()).collect();
    let doc = format!(
        "# Table 1 of the paper, reproduced\n\n\
         Written by `pct-paper table1` from `table1-runs.csv` (one line per training run). Command, from the\n\
         repository root, release build of `pct-learned`:\n\n\
         ```\nRAYON_NUM_THREADS=1 nice -n 19 pct-paper table1 --train {} --val {} --train-sweeps {} --val-sweeps {} \\\n  \
         --steps {} --batch-points {} --lr {:e} --seeds {}\n```\n\n\
         - Budget, the same for every row and seed: {budget}.\n\
         - The paper's scale: 400 training and 100 test sweeps, KITTI; its number of epochs is not given.\n\
         - Protocol (voxel rule, ratio, metrics): `learned/src/paper/protocol.rs` and `README.md` here.\n\
         - Each cell: the paper's value / ours, mean ± sample standard deviation over the seeds. Ours are\n  \
         means over every 3 x 3 x 10 m voxel of the evaluation sweeps, in metres (EMD, Mean) and\n  \
         square metres (CD, Variance, MSE); the paper gives no units. Whole-sweep MSE: original ->\n  \
         reconstruction over the whole sweep, mean over sweeps.\n\n{md}",
        a.train.display(),
        a.val.display(),
        a.train_sweeps,
        a.val_sweeps,
        a.steps,
        a.batch_points,
        a.lr,
        seeds.join(",")
    );
    write_atomic(&a.out_dir.join("table1.csv"), &csv)?;
    write_atomic(&a.out_dir.join("table1.md"), &doc)?;
    println!("{md}\nbudget: {budget}");
    Ok(())
}

/// One point of Fig. 4: per seed, the mean over sweeps of the whole-sweep MSE, and the ratio.
fn fig4_line(method: &str, l: usize, per_seed: &[(f64, f64)]) -> String {
    let (mse, sd) = mean_sd(&per_seed.iter().map(|x| x.0).collect::<Vec<_>>());
    let (ratio, _) = mean_sd(&per_seed.iter().map(|x| x.1).collect::<Vec<_>>());
    format!("{method},{l},{ratio:.6},{mse:.6e},{sd:.3e}")
}

fn fig4(
    a: &Args,
    code_lens: &[usize],
    learned: &[String],
    reuse: bool,
    shipped: Option<&Path>,
    baseline_seeds: &[u64],
) -> Result<(), String> {
    let kinds: Vec<EncoderKind> = learned
        .iter()
        .map(|s| match s.as_str() {
            "PCT-GIN" => Ok(EncoderKind::Gin),
            "PointNet" => Ok(EncoderKind::PointNet),
            "DGCNN" => Ok(EncoderKind::Dgcnn),
            _ => Err(format!("--learned: unknown method {s:?} (PCT-GIN, PointNet, DGCNN)")),
        })
        .collect::<Result<_, _>>()?;
    let (train, val) = load(a)?;
    let runs_path = a.out_dir.join("fig4-runs.csv");
    let mut lines = Vec::new();
    let total_points: f64 = val.iter().map(|s| s.positions.len() as f64).sum();
    let voxels: usize = val.iter().map(|s| s.voxels.len()).sum();
    for &l in code_lens {
        // The competitors keep l numbers per voxel: l / 3 points (G-Random: as many in all).
        let per_voxel = (l / 3).max(1);
        type Method = fn(&PaperSweep, usize, u64) -> Vec<[f64; 3]>;
        let methods: [(&str, Method); 3] = [
            ("G-Random", |s, l, seed| g_random(s, (l * s.voxels.len()).div_ceil(3), seed)),
            ("V-Random", |s, l, seed| v_random(s, (l / 3).max(1), seed)),
            ("V-Kmeans", |s, l, seed| v_kmeans(s, (l / 3).max(1), seed)),
        ];
        for (name, run) in methods {
            let t = Instant::now();
            let mut per_seed = Vec::new();
            for &seed in baseline_seeds {
                let mut mse = Vec::new();
                let mut kept = 0usize;
                for s in &val {
                    let k = run(s, l, seed);
                    kept += k.len();
                    mse.push(pct::metrics::distortion(&s.positions, &k).mse_orig_to_rec);
                }
                per_seed.push((mean_sd(&mse).0, 3.0 * kept as f64 / (3.0 * total_points)));
            }
            let line = fig4_line(name, l, &per_seed);
            eprintln!("{line} ({per_voxel} points per voxel, {:.1} s)", t.elapsed().as_secs_f64());
            lines.push(line);
        }
        for &kind in &kinds {
            let config = BEST_ROW.config(l);
            let mut per_seed = Vec::new();
            if kind == EncoderKind::Gin && l == 18 && reuse {
                let runs = read_runs(&a.out_dir.join("table1-runs.csv"))?;
                per_seed = runs.iter().filter(|r| r.row == 6).map(|r| (r.sweep_mse, r.ratio)).collect();
                if per_seed.is_empty() {
                    return Err("--reuse-table1: table1-runs.csv has no row 6".into());
                }
            } else {
                let pieces = training_pieces(&train, 8, config.k_max());
                for &seed in &a.seeds {
                    let (net, stats) = train_net(kind, &config, &pieces, budget(a), seed)?;
                    let e = evaluate_net(&net, &config, &val, a.batch_points);
                    let (mse, _) = mean_sd(&e.sweep_mse);
                    append(
                        &runs_path,
                        "method,l,seed,sweep_mse,ratio,train_s,final_loss,params",
                        &format!(
                            "{},{l},{seed},{mse:.6e},{:.6e},{:.1},{:.6e},{}",
                            kind.name(),
                            e.ratio.value(),
                            stats.seconds,
                            stats.final_loss,
                            stats.params
                        ),
                    )?;
                    eprintln!("{} l {l} seed {seed}: MSE {mse:.3e}, train {:.0} s", kind.name(), stats.seconds);
                    per_seed.push((mse, e.ratio.value()));
                }
            }
            let line = fig4_line(kind.name(), l, &per_seed);
            eprintln!("{line}");
            lines.push(line);
        }
    }
    let csv = format!("method,l,ratio,mse,mse_sd\n{}\n", lines.join("\n"));
    write_atomic(&a.out_dir.join("fig4.csv"), &csv)?;
    print!("{csv}");
    if let Some(dir) = shipped {
        let mut shipped_lines = Vec::new();
        let files = pct_learned::data::sweep_files(&a.val)?.into_iter().take(a.val_sweeps).collect::<Vec<_>>();
        for l in [9usize, 18, 36, 72] {
            let path = dir.join(format!("pct-gin-l{l}.pctm"));
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let model = pct::learned::Model::from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
            let r = pct_learned::eval::evaluate(&model, &files, [1.0, 1.0, 10.0])?;
            let line = format!("PCT-GIN-shipped,{l},{:.6},{:.6e},0", r.ratio, r.mse_orig_to_rec);
            eprintln!("{line} ({})", path.display());
            shipped_lines.push(line);
        }
        let text = format!("method,l,ratio,mse,mse_sd\n{}\n", shipped_lines.join("\n"));
        write_atomic(&a.out_dir.join("fig4-shipped.csv"), &text)?;
    }
    eprintln!(
        "fig4: {} val sweeps, {voxels} voxels of {:?} m, decoder {DECODER_POINTS} points; budget: {}",
        val.len(),
        PAPER_VOXEL,
        budget_text(a, 0)
    );
    Ok(())
}

fn voxels(a: &Args, sizes: &str) -> Result<(), String> {
    let mut list = Vec::new();
    for s in sizes.split(':') {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("--sizes {s:?}: {e}"))?;
        match v.as_slice() {
            [x, y, z] if v.iter().all(|c| c.is_finite() && *c > 0.0) => list.push([*x, *y, *z]),
            _ => return Err(format!("--sizes: {s:?} is not three positive sizes x,y,z")),
        }
    }
    for (dir, count) in [(&a.train, a.train_sweeps), (&a.val, a.val_sweeps)] {
        let files: Vec<PathBuf> = pct_learned::data::sweep_files(dir)?.into_iter().take(count).collect();
        let sweeps: Vec<Vec<[f64; 3]>> =
            files.iter().map(|f| pct_learned::data::read_sweep(f)).collect::<Result<_, _>>()?;
        for size in &list {
            let ratios: Vec<f64> = sweeps
                .iter()
                .map(|p| {
                    let s = pct_learned::paper::protocol::cut_sweep(p.clone(), *size, 1);
                    18.0 * s.voxels.len() as f64 / (3.0 * p.len() as f64)
                })
                .collect();
            let (m, sd) = mean_sd(&ratios);
            let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ratios.iter().copied().fold(0.0, f64::max);
            println!(
                "{} ({} sweeps), voxel {size:?} m: ratio at l = 18 {:.2} % (sd {:.2}, {:.2}-{:.2}), {:.0} points per voxel",
                dir.display(),
                sweeps.len(),
                100.0 * m,
                100.0 * sd,
                100.0 * lo,
                100.0 * hi,
                6.0 / m
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let a = Args::parse();
    if let Err(e) = std::fs::create_dir_all(&a.out_dir) {
        eprintln!("pct-paper: {}: {e}", a.out_dir.display());
        return ExitCode::FAILURE;
    }
    let r = match &a.what {
        What::Table1 { rows, from_runs } => table1(&a, rows, *from_runs),
        What::Fig4 { code_lens, learned, reuse_table1, shipped, baseline_seeds } => {
            fig4(&a, code_lens, learned, *reuse_table1, shipped.as_deref(), baseline_seeds)
        }
        What::Voxels { sizes } => voxels(&a, sizes),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pct-paper: {e}");
            ExitCode::FAILURE
        }
    }
}
