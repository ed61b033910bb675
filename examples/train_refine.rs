//! Trains refinement filter 2 (spec §10.1): a perceptron that predicts where, inside its cell, an
//! occupied cell's input points lie on average, from which of its 124 neighbours (5 × 5 × 5) are
//! occupied. Samples: every occupied cell of `NTRAIN` training sweeps spread evenly over the sorted list at steps 0.1, 0.2 and
//! 0.4 m; each drawn with a random one of the eight mirrorings and swaps of x and y (a sweep has no
//! preferred horizontal direction). Adam on the mean squared offset error, seeded, one thread, so
//! the same command gives the same table. Then the D1 gain on `VAL` is measured and written into
//! the table's header with the command.
//!
//! `cargo run --release --example train_refine -- TRAIN VAL NTRAIN EPOCHS SEED > spec/tables/rfin-2.txt`
#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // a training tool: index loops over several arrays

use pct::formats::{self, Format};
use pct::metrics::{distortion, KITTI_PSNR_PEAK};
#[path = "common/refine_cells.rs"]
mod refine_cells;

use refine_cells::R;
const SIDE: i32 = 2 * R + 1;
const NIN: usize = 124;
const H1: usize = 48;
const H2: usize = 16;
/// Rows of the first layer: one per neighbour offset, the centre row being its bias.
const ROWS: usize = 125;

fn load(f: &std::path::Path) -> Vec<[f64; 3]> {
    let bytes = std::fs::read(f).unwrap();
    formats::read(&bytes, Format::from_extension(f).unwrap(), &pct::Budget::new(pct::Limits::default()))
        .unwrap()
        .positions
}

fn idx(d: [i32; 3]) -> usize {
    let i = (((d[2] + R) * SIDE + (d[1] + R)) * SIDE + (d[0] + R)) as usize;
    if i > 62 {
        i - 1
    } else {
        i
    }
}

type Sample = (Vec<u8>, [f32; 3]);

/// The occupied cells of a sweep at `step`: their neighbours' rows and mean offset, and centres.
fn samples(pts: &[[f64; 3]], step: f64) -> (Vec<Sample>, Vec<[f64; 3]>) {
    let (lo, cells) = refine_cells::cell_samples(pts, step);
    cells
        .iter()
        .map(|s| {
            let rows = s.neighbours.iter().map(|&d| idx(d) as u8).collect();
            let centre = std::array::from_fn(|a| lo[a] + s.cell[a] as f64 * step);
            ((rows, s.target.map(|t| t as f32)), centre)
        })
        .unzip()
}

struct Mlp {
    w1: Vec<f32>, // NIN x H1
    b1: Vec<f32>,
    w2: Vec<f32>, // H1 x H2
    b2: Vec<f32>,
    w3: Vec<f32>, // H2 x 3
    b3: Vec<f32>,
}

impl Mlp {
    fn params(&mut self) -> Vec<&mut Vec<f32>> {
        vec![&mut self.w1, &mut self.b1, &mut self.w2, &mut self.b2, &mut self.w3, &mut self.b3]
    }
    fn forward(&self, x: &[u8], h1: &mut [f32; H1], h2: &mut [f32; H2]) -> [f32; 3] {
        h1.copy_from_slice(&self.b1);
        for &i in x {
            let row = &self.w1[i as usize * H1..(i as usize + 1) * H1];
            for j in 0..H1 {
                h1[j] += row[j];
            }
        }
        h1.iter_mut().for_each(|v| *v = v.max(0.0));
        h2.copy_from_slice(&self.b2);
        for i in 0..H1 {
            if h1[i] > 0.0 {
                for j in 0..H2 {
                    h2[j] += h1[i] * self.w2[i * H2 + j];
                }
            }
        }
        h2.iter_mut().for_each(|v| *v = v.max(0.0));
        let mut o = [self.b3[0], self.b3[1], self.b3[2]];
        for i in 0..H2 {
            for a in 0..3 {
                o[a] += h2[i] * self.w3[i * 3 + a];
            }
        }
        o
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let list = |d: &str| {
        let mut v: Vec<_> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()).collect();
        v.sort();
        v
    };
    let (train, val) = (list(&args[1]), list(&args[2]));
    let ntrain: usize = args[3].parse().unwrap();
    let epochs: usize = args[4].parse().unwrap();
    let mut seed: u64 = args[5].parse().unwrap();
    let mut rnd = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut data: Vec<Sample> = Vec::new();
    let every = (train.len() / ntrain).max(1);
    for f in train.iter().step_by(every).take(ntrain) {
        let pts = load(f);
        for step in [0.1, 0.2, 0.4] {
            data.extend(samples(&pts, step).0);
        }
    }
    eprintln!("{} samples", data.len());
    // D4 maps of (x, y) on neighbour indices.
    let mut maps = vec![[0u8; NIN]; 8];
    for g in 0..8usize {
        for dz in -R..=R {
            for dy in -R..=R {
                for dx in -R..=R {
                    if (dx, dy, dz) == (0, 0, 0) {
                        continue;
                    }
                    let (mut x, mut y) = if g & 1 != 0 { (dy, dx) } else { (dx, dy) };
                    if g & 2 != 0 {
                        x = -x;
                    }
                    if g & 4 != 0 {
                        y = -y;
                    }
                    maps[g][idx([dx, dy, dz])] = idx([x, y, dz]) as u8;
                }
            }
        }
    }
    let tmap = |g: usize, t: [f32; 3]| -> [f32; 3] {
        let (mut x, mut y) = if g & 1 != 0 { (t[1], t[0]) } else { (t[0], t[1]) };
        if g & 2 != 0 {
            x = -x;
        }
        if g & 4 != 0 {
            y = -y;
        }
        [x, y, t[2]]
    };
    let init = |n: usize, fan: usize, r: &mut dyn FnMut() -> f64| -> Vec<f32> {
        let s = (2.0 / fan as f64).sqrt();
        (0..n).map(|_| ((r() * 2.0 - 1.0) * s * 1.7) as f32).collect()
    };
    let mut net = Mlp {
        w1: init(NIN * H1, 16, &mut rnd),
        b1: vec![0.0; H1],
        w2: init(H1 * H2, H1, &mut rnd),
        b2: vec![0.0; H2],
        w3: init(H2 * 3, H2, &mut rnd).iter().map(|v| v * 0.1).collect(),
        b3: vec![0.0; 3],
    };
    let sizes: Vec<usize> = net.params().iter().map(|p| p.len()).collect();
    let mut m: Vec<Vec<f32>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
    let mut v: Vec<Vec<f32>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
    let mut g: Vec<Vec<f32>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
    let batch = 256;
    let mut t = 0;
    let steps_per_epoch = data.len() / batch;
    for epoch in 0..epochs {
        let mut loss_sum = 0.0;
        for s in 0..steps_per_epoch {
            let lr = 1e-3 * if epoch + 1 == epochs && s > steps_per_epoch / 2 { 0.3 } else { 1.0 };
            g.iter_mut().for_each(|x| x.iter_mut().for_each(|y| *y = 0.0));
            for _ in 0..batch {
                let k = (rnd() * data.len() as f64) as usize % data.len();
                let gi = (rnd() * 8.0) as usize % 8;
                let x: Vec<u8> = data[k].0.iter().map(|&i| maps[gi][i as usize]).collect();
                let tg = tmap(gi, data[k].1);
                let (mut h1, mut h2) = ([0f32; H1], [0f32; H2]);
                let o = net.forward(&x, &mut h1, &mut h2);
                let d: [f32; 3] = std::array::from_fn(|a| o[a] - tg[a]);
                loss_sum += d.iter().map(|x| (x * x) as f64).sum::<f64>();
                // backward
                let mut gh2 = [0f32; H2];
                for i in 0..H2 {
                    for a in 0..3 {
                        g[4][i * 3 + a] += h2[i] * d[a];
                        gh2[i] += net.w3[i * 3 + a] * d[a];
                    }
                    if h2[i] <= 0.0 {
                        gh2[i] = 0.0;
                    }
                }
                (0..3).for_each(|a| g[5][a] += d[a]);
                let mut gh1 = [0f32; H1];
                for i in 0..H1 {
                    if h1[i] > 0.0 {
                        for j in 0..H2 {
                            g[2][i * H2 + j] += h1[i] * gh2[j];
                            gh1[i] += net.w2[i * H2 + j] * gh2[j];
                        }
                    }
                }
                (0..H2).for_each(|j| g[3][j] += gh2[j]);
                for &i in &x {
                    for j in 0..H1 {
                        g[0][i as usize * H1 + j] += gh1[j];
                    }
                }
                (0..H1).for_each(|j| g[1][j] += gh1[j]);
            }
            t += 1;
            let (b1, b2) = (0.9f32, 0.999f32);
            let mut params = net.params();
            for p in 0..params.len() {
                for i in 0..params[p].len() {
                    let gr = g[p][i] / batch as f32;
                    m[p][i] = b1 * m[p][i] + (1.0 - b1) * gr;
                    v[p][i] = b2 * v[p][i] + (1.0 - b2) * gr * gr;
                    let mh = m[p][i] / (1.0 - b1.powi(t));
                    let vh = v[p][i] / (1.0 - b2.powi(t));
                    params[p][i] -= lr as f32 * mh / (vh.sqrt() + 1e-8);
                }
            }
        }
        eprintln!("epoch {epoch}: train mse {:.5}", loss_sum / (steps_per_epoch * batch) as f64);
    }
    let mut report = Vec::new();
    for step in [0.05, 0.1, 0.2, 0.4] {
        let (mut base, mut refined) = (0.0, 0.0);
        for f in &val {
            let pts = load(f);
            let (s, centres) = samples(&pts, step);
            let rec: Vec<[f64; 3]> = s
                .iter()
                .zip(&centres)
                .map(|((x, _), c)| {
                    let (mut h1, mut h2) = ([0f32; H1], [0f32; H2]);
                    let o = net.forward(x, &mut h1, &mut h2);
                    std::array::from_fn(|a| c[a] + (o[a] as f64).clamp(-0.5, 0.5) * step)
                })
                .collect();
            base += distortion(&pts, &centres).d1_psnr(KITTI_PSNR_PEAK);
            refined += distortion(&pts, &rec).d1_psnr(KITTI_PSNR_PEAK);
        }
        let n = val.len() as f64;
        report.push(format!("{step} m: {:.2} -> {:.2} dB", base / n, refined / n));
    }
    let files = |v: &[std::path::PathBuf]| v.len();
    println!("# PCT refinement filter 2 (spec §10.1): a perceptron from the occupancy of a cell's 124");
    println!("# neighbours to the in-cell offset of its points. Line `mlp 125 H1 H2 3`, then the first");
    println!("# layer (125 rows of H1, one per offset d = (dx, dy, dz) in -2..=2, z slowest, x fastest,");
    println!("# the row d = (0, 0, 0) being its bias), the second (H1 rows of H2, then its bias row),");
    println!("# the third (H2 rows of 3, then its bias row). f32 values, offsets in cells.");
    println!(
        "# Trained by: cargo run --release --example train_refine -- {} {} {ntrain} {epochs} {}",
        args[1], args[2], args[5]
    );
    println!(
        "# on {} samples from {ntrain} of {} files; D1 PSNR on {} files of {}, centres -> refined:",
        data.len(),
        files(&train),
        files(&val),
        args[2]
    );
    println!("# {}", report.join(", "));
    println!("mlp {ROWS} {H1} {H2} 3");
    let line = |v: &[f32]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(" ");
    for r in 0..ROWS {
        if r == ROWS / 2 {
            println!("{}", line(&net.b1));
        } else {
            let i = if r > ROWS / 2 { r - 1 } else { r };
            println!("{}", line(&net.w1[i * H1..(i + 1) * H1]));
        }
    }
    for i in 0..H1 {
        println!("{}", line(&net.w2[i * H2..(i + 1) * H2]));
    }
    println!("{}", line(&net.b2));
    for i in 0..H2 {
        println!("{}", line(&net.w3[i * 3..(i + 1) * 3]));
    }
    println!("{}", line(&net.b3));
}
