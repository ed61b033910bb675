//! Fits the refinement filter of spec §10.1: a linear predictor of where, inside its cell, an
//! occupied cell's input points lie on average, from which of its 124 neighbours (5 × 5 × 5) are
//! occupied. Least squares over every occupied cell of the training sweeps at each step, with the
//! eight mirrorings and swaps of x and y (a sweep has no preferred horizontal direction); the
//! weights are written in units of 2^-16 cell as the table `spec/tables/rfin-1.txt`.
//!
//! `cargo run --release --example fit_refine -- ../shared/data/kitti/train 0.1,0.2,0.4 > spec/tables/rfin-1.txt`
#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // a training tool: index loops over several arrays

use pct::formats::{self, Format};
#[path = "common/refine_cells.rs"]
mod refine_cells;

use refine_cells::R;
const SIDE: usize = (2 * R + 1) as usize;
const N: usize = SIDE * SIDE * SIDE;

/// Row of offset d (each component in -R..=R): z slowest, x fastest, as the table lists them.
fn row(d: [i32; 3]) -> usize {
    (((d[2] + R) as usize * SIDE) + (d[1] + R) as usize) * SIDE + (d[0] + R) as usize
}

fn cholesky_solve(a: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let s = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            l[i][j] = if i == j { s.max(1e-12).sqrt() } else { s / l[j][j] };
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut files: Vec<_> = std::fs::read_dir(&args[1]).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|f| Format::from_extension(f).is_some());
    files.sort();
    let steps: Vec<f64> = args[2].split(',').map(|s| s.parse().unwrap()).collect();
    // Normal equations; row 0 of `row` numbering is replaced by the bias (d = 0 is never a neighbour).
    let bias = row([0, 0, 0]);
    let mut ata = vec![vec![0.0f64; N]; N];
    let mut atb = vec![vec![0.0f64; N]; 3];
    let mut samples = 0u64;
    // The eight maps of (x, y): optional swap, then optional mirror of each.
    let maps: Vec<(bool, i32, i32)> =
        (0..8).map(|g| (g & 1 != 0, if g & 2 != 0 { -1 } else { 1 }, if g & 4 != 0 { -1 } else { 1 })).collect();
    let apply = |g: (bool, i32, i32), v: [f64; 3]| -> [f64; 3] {
        let (x, y) = if g.0 { (v[1], v[0]) } else { (v[0], v[1]) };
        [x * g.1 as f64, y * g.2 as f64, v[2]]
    };
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let cloud =
            formats::read(&bytes, Format::from_extension(f).unwrap(), &pct::Budget::new(pct::Limits::default()))
                .unwrap();
        let pts = &cloud.positions;
        for &step in &steps {
            for sample in refine_cells::cell_samples(pts, step).1 {
                let nb: Vec<[f64; 3]> = sample.neighbours.iter().map(|d| d.map(f64::from)).collect();
                let t = sample.target;
                for &g in &maps {
                    let mut idx: Vec<usize> = nb
                        .iter()
                        .map(|&d| {
                            let m = apply(g, d);
                            row([m[0] as i32, m[1] as i32, m[2] as i32])
                        })
                        .collect();
                    idx.push(bias);
                    let tg = apply(g, t);
                    for &i in &idx {
                        for &j in &idx {
                            ata[i][j] += 1.0;
                        }
                        (0..3).for_each(|a| atb[a][i] += tg[a]);
                    }
                }
                samples += 1;
            }
        }
    }
    // A light ridge keeps rarely seen neighbours from taking large weights.
    (0..N).for_each(|i| ata[i][i] += 1.0);
    let w: Vec<Vec<f64>> = (0..3).map(|a| cholesky_solve(&ata, &atb[a])).collect();
    println!("# PCT refinement filter 1 (spec §10.1): linear prediction of the in-cell offset of an");
    println!("# occupied cell from its occupied neighbours. One row per offset d = (dx, dy, dz) in");
    println!("# -2..=2, z slowest, x fastest; the row d = (0, 0, 0) is the constant term. wx, wy, wz");
    println!("# are the weights along x, y, z in units of 2^-16 cell.");
    println!("# Fitted by: cargo run --release --example fit_refine -- {} {}", args[1], args[2]);
    println!("# from {} files, {samples} occupied cells (x 8 mirrorings/swaps of x and y).", files.len());
    println!("# dx dy dz wx wy wz");
    for dz in -R..=R {
        for dy in -R..=R {
            for dx in -R..=R {
                let i = row([dx, dy, dz]);
                let q: Vec<i64> = (0..3).map(|a| (w[a][i] * 65536.0).round() as i64).collect();
                println!("{dx} {dy} {dz} {} {} {}", q[0], q[1], q[2]);
            }
        }
    }
}
