//! Fits ring filter 1 (spec §10.5): for each coordinate (range, elevation, azimuth) of a
//! scan-order point and each of the 125 ways its three pairs of ring neighbours fall, the weights
//! of the pairs' second differences that best predict where, inside its cell, the input point lay.
//! Least squares (no randomness) over every point of every `EVERY`-th KITTI `train` sweep at each
//! step, each sweep quantised about the sensor (KITTI's origin) in chunks of the encoder's default
//! size, ring after ring (lag 1, as KITTI's files are written), targets and differences in units of
//! the point's own cell. Writes the table `spec/tables/ring-1.txt`, with this command and the D1
//! gain on `val` in its header.
//!
//! `cargo run --release --example train_ring_filter -- ../shared/data/kitti/train ../shared/data/kitti/val 0.01,0.02,0.05 4 > spec/tables/ring-1.txt`
#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // a training tool: index loops over several arrays

use pct::codec::scan::ring_filter::{features, fine_coordinates, RingFilter, Rings, PAIRS, PATTERNS, STATES};
use pct::codec::scan::{position, quantise, Spherical};
use pct::formats::{self, Format};
use pct::metrics::{distortion, KITTI_PSNR_PEAK};
use pct::{Budget, Limits};

/// The encoder's default chunk (`EncodeOptions::chunk_points`): rings end at a chunk's end.
const CHUNK: usize = 32768;

fn sweeps(dir: &str) -> Vec<std::path::PathBuf> {
    let mut f: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    f.retain(|p| Format::from_extension(p).is_some());
    f.sort();
    f
}

fn read(path: &std::path::Path) -> Vec<[f64; 3]> {
    let bytes = std::fs::read(path).unwrap();
    let format = Format::detect(path, &bytes).unwrap();
    formats::read(&bytes, format, &Budget::new(Limits::default())).unwrap().positions
}

/// The input point's coordinates in fine units (range 2^-8 step, angles 2^-24 rad), unrounded.
fn truth(p: [f64; 3], step: f64) -> [f64; 3] {
    let rho = p[0].hypot(p[1]);
    let fine = (1u64 << 24) as f64;
    [rho.hypot(p[2]) / step * 256.0, p[2].atan2(rho) * fine, p[1].atan2(p[0]) * fine]
}

fn quantised(p: &[[f64; 3]], step: f64) -> Vec<Spherical> {
    p.iter().map(|&x| quantise(x, step).unwrap()).collect()
}

/// Solves the normal equations of the pairs a pattern keeps (Gauss-Jordan; a tiny ridge keeps an
/// unseen pattern at zero).
fn solve(a: [[f64; PAIRS]; PAIRS], b: [f64; PAIRS], pattern: usize) -> [f64; PAIRS] {
    let kept: Vec<usize> = (0..PAIRS).filter(|&i| pattern / STATES.pow(i as u32) % STATES != 0).collect();
    let n = kept.len();
    let mut m: Vec<Vec<f64>> = kept
        .iter()
        .enumerate()
        .map(|(r, &i)| {
            let mut row: Vec<f64> =
                kept.iter().enumerate().map(|(c, &k)| a[i][k] + if r == c { 1e-6 } else { 0.0 }).collect();
            row.push(b[i]);
            row
        })
        .collect();
    for col in 0..n {
        let pivot = m[col][col];
        for r in 0..n {
            if r != col {
                let f = m[r][col] / pivot;
                for c in 0..=n {
                    m[r][c] -= f * m[col][c];
                }
            }
        }
    }
    let mut x = [0.0; PAIRS];
    for (r, &i) in kept.iter().enumerate() {
        x[i] = m[r][n] / m[r][r];
    }
    x
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let train = sweeps(&args[1]);
    let val = sweeps(&args[2]);
    let steps: Vec<f64> = args[3].split(',').map(|s| s.parse().unwrap()).collect();
    let every: usize = args[4].parse().unwrap();
    let mut ata = vec![[[[0.0f64; PAIRS]; PAIRS]; PATTERNS]; 3];
    let mut atb = vec![[[0.0f64; PAIRS]; PATTERNS]; 3];
    let (mut files, mut samples) = (0, 0u64);
    for path in train.iter().step_by(every) {
        let p = read(path);
        files += 1;
        for &step in &steps {
            let q = quantised(&p, step);
            for (s, chunk) in q.chunks(CHUNK).enumerate() {
                let ring: Vec<[i64; 3]> = chunk.iter().map(|x| fine_coordinates(x).0).collect();
                for t in 0..chunk.len() {
                    let (f, u) = fine_coordinates(&chunk[t]);
                    let target = truth(p[s * CHUNK + t], step);
                    for a in 0..3 {
                        let (pattern, d) = features(&ring, t, a);
                        let y = (target[a] - f[a] as f64) / u[a] as f64;
                        let x = d.map(|v| v as f64 / u[a] as f64);
                        for i in 0..PAIRS {
                            for k in 0..PAIRS {
                                ata[a][pattern][i][k] += x[i] * x[k];
                            }
                            atb[a][pattern][i] += x[i] * y;
                        }
                    }
                    samples += 1;
                }
            }
        }
    }
    let mut rows = String::new();
    for a in 0..3 {
        for pattern in 0..PATTERNS {
            let w = solve(ata[a][pattern], atb[a][pattern], pattern).map(|v| (v * 65536.0).round() as i64);
            rows += &format!("{a} {pattern} {} {} {}\n", w[0], w[1], w[2]);
        }
    }
    let filter = RingFilter::parse(&rows).expect("the fitted table parses");
    let mut gains = String::new();
    for &step in &steps {
        let (mut before, mut after) = (0.0, 0.0);
        for path in &val {
            let p = read(path);
            let q = quantised(&p, step);
            let plain: Vec<[f64; 3]> = q.iter().map(|&s| position([0.0; 3], s, step)).collect();
            let moved: Vec<[f64; 3]> =
                q.chunks(CHUNK).flat_map(|c| filter.positions([0.0; 3], c, &Rings::Lag(1), step)).collect();
            before += distortion(&p, &plain).d1_psnr(KITTI_PSNR_PEAK);
            after += distortion(&p, &moved).d1_psnr(KITTI_PSNR_PEAK);
        }
        let n = val.len() as f64;
        gains += &format!(
            "# step {step}: D1 {:.3} -> {:.3} dB ({:+.3}), mean of {} val sweeps\n",
            before / n,
            after / n,
            (after - before) / n,
            val.len()
        );
    }
    eprint!("{gains}");
    print!(
        "# PCT ring filter 1 (spec §10.5): the move of a scan-order point within its cell from the\n\
         # second differences p_i of its coordinate against its i-th ring neighbours on both sides.\n\
         # One line per coordinate a (0 range, 1 elevation, 2 azimuth) and pattern\n\
         # (s_1 + 5 s_2 + 25 s_3, s_i the state of pair i): a pattern w_1 w_2 w_3, weights in\n\
         # units of 2^-16.\n\
         # Fitted by: cargo run --release --example train_ring_filter -- {} {} {} {every}\n\
         # (least squares, no randomness) on {files} sweeps, {samples} points x 3 coordinates.\n\
         # D1 PSNR on val, quantised about the sensor, ring after ring, in chunks of {CHUNK}:\n\
         {gains}",
        args[1], args[2], args[3]
    );
    print!("{rows}");
}
