//! Fits table 1 of trained initial contexts (spec §8.3.8): for each context of the direct mode
//! (the trie's single / lone / both / side decisions and its two duplicate counts), the start
//! state (`p0`, `seen`) from which the first bits each chunk codes with it cost the least, over
//! every `EVERY`-th KITTI `train` sweep coded on the grid at each step (default voxels and chunks,
//! every voxel direct). No randomness: a rerun writes the same bytes. Writes the table
//! `spec/tables/ctx-1.txt` with this command and what the fitted starts save on `val` in its header.
//!
//! `cargo run --release --example train_contexts -- ../shared/data/kitti/train ../shared/data/kitti/val 0.001,0.01,0.05,0.2 2 > spec/tables/ctx-1.txt`
#![allow(clippy::unwrap_used)] // a training tool

use pct::codec::priors::Tally;
use pct::codec::EncodeOptions;
use pct::formats::{self, Format};
use pct::{Budget, Limits, PointCloud};

fn sweeps(dir: &str) -> Vec<std::path::PathBuf> {
    let mut f: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    f.retain(|p| Format::from_extension(p).is_some());
    f.sort();
    f
}

fn read(path: &std::path::Path) -> PointCloud {
    let bytes = std::fs::read(path).unwrap();
    let format = Format::detect(path, &bytes).unwrap();
    formats::read(&bytes, format, &Budget::new(Limits::default())).unwrap()
}

fn tally(files: &[std::path::PathBuf], steps: &[f64]) -> Tally {
    let mut t = Tally::default();
    for f in files {
        let cloud = read(f);
        for &step in steps {
            t.add_grid(&cloud, &EncodeOptions { step, ..EncodeOptions::default() }).unwrap();
        }
    }
    t
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: train_contexts TRAIN_DIR VAL_DIR STEPS(comma-separated) EVERY");
        std::process::exit(2);
    }
    let steps: Vec<f64> = args[3].split(',').map(|s| s.parse().unwrap()).collect();
    let every: usize = args[4].parse().unwrap();
    let train: Vec<_> = sweeps(&args[1]).into_iter().step_by(every.max(1)).collect();
    let val = sweeps(&args[2]);
    let t = tally(&train, &steps);
    let table = t.fit();
    let mut header = String::new();
    header.push_str("# PCT context table 1 (spec §8.3.8): the state each context of the direct mode starts a\n");
    header
        .push_str("# chunk at, one line per context: model, index, p0 (probability of a 0 in 2^-16), seen (0..=7).\n");
    header.push_str(&format!(
        "# Fitted by: cargo run --release --example train_contexts -- {} {} {} {every}\n",
        args[1], args[2], args[3]
    ));
    header.push_str(&format!(
        "# on {} sweeps at {} steps: {} chunks for the busiest context; each context's first 64 bits a chunk.\n",
        train.len(),
        steps.len(),
        t.chunks()
    ));
    header.push_str(&format!("# Those bits on {} val sweeps, from fresh contexts and from these:\n", val.len()));
    for &step in &steps {
        let (fresh, fitted) = tally(&val, &[step]).cost(&table);
        let change = 100.0 * (fitted / fresh - 1.0);
        header.push_str(&format!("# step {step}: {fresh:.0} -> {fitted:.0} bits ({change:+.2} %)\n"));
    }
    print!("{}", table.to_text(&header));
}
