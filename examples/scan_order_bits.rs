//! How many bits a sweep would need if its points were coded in the sensor's own order, in
//! spherical coordinates, as G-PCC's predictive geometry does: an estimate (ideal adaptive coding
//! of Exp-Golomb-style magnitude classes, raw mantissa and sign bits), not a codec. It measures a
//! lever a future `scan` chunk mode could pull at fine steps; see doc/learned.md ("Coding in the
//! sensor's order").
//!
//! Each point is quantised in spherical coordinates around the origin (the sensor in KITTI and
//! Ouster sweeps): the range `r` at the step, the azimuth and elevation on a grid of 2^-k rad with
//! the smallest k whose arc at that range is at most one step. So every point lies within half a
//! step of its input along the ray and within half a step of arc across it, as a direct cell's
//! points lie within half a step per axis. Two predictors, each residual coded in contexts by the
//! previous residual's magnitude class:
//!
//! - `previous`: the previous point in the file, its azimuth advanced by the sweep's median step
//!   (a sensor that writes ring after ring, as KITTI's HDL-64E files do);
//! - `beam`: the point's beam (its elevation, in buckets of 2^-9 rad) predicted as the beam that
//!   followed the previous point's beam last time (ring-major or column-major order alike), then
//!   range, elevation and azimuth from that beam's last point.
//!
//! `cargo run --release --example scan_order_bits -- DIR STEP[,STEP...]`
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;

/// Finest angular unit: 2^-24 rad (0.06 mm of arc at 1 km).
const FINE: i32 = 24;

/// Adaptive magnitude classes per context (counts with a 1/2 prior), mantissa and sign raw.
#[derive(Default)]
struct Coder {
    classes: HashMap<(usize, u32), [f64; 48]>,
    bits: f64,
}

impl Coder {
    fn code(&mut self, ctx: (usize, u32), v: i64) {
        let m = v.unsigned_abs();
        let k = (64 - m.leading_zeros()) as usize;
        let c = self.classes.entry(ctx).or_insert([0.5; 48]);
        self.bits -= (c[k] / c.iter().sum::<f64>()).log2();
        c[k] += 1.0;
        self.bits += k.saturating_sub(1) as f64 + (k > 0) as u32 as f64;
    }
}

fn class(v: i64) -> u32 {
    (64 - v.unsigned_abs().leading_zeros()).min(12)
}

/// A point quantised in spherical coordinates: range in steps, angles in 2^-k rad.
struct Spherical {
    r: i64,
    k: i32,
    theta: i64,
    phi: i64,
}

fn quantise(p: [f64; 3], step: f64) -> Spherical {
    let rho = p[0].hypot(p[1]);
    let r = (rho.hypot(p[2]) / step).round() as i64;
    let k = ((r.max(1) as f64).log2().ceil() as i32).clamp(0, FINE);
    let unit = (1u64 << k) as f64;
    Spherical { r, k, theta: (p[2].atan2(rho) * unit).round() as i64, phi: (p[1].atan2(p[0]) * unit).round() as i64 }
}

fn position(s: &Spherical, step: f64) -> [f64; 3] {
    let (r, grid) = (s.r as f64 * step, (2.0f64).powi(-s.k));
    let (t, f) = (s.theta as f64 * grid, s.phi as f64 * grid);
    [r * t.cos() * f.cos(), r * t.cos() * f.sin(), r * t.sin()]
}

/// `fine` (2^-24 rad units) rounded to the point's grid of 2^-k rad.
fn to_grid(fine: i64, k: i32) -> i64 {
    let sh = FINE - k;
    (fine + ((1i64 << sh) >> 1)) >> sh
}

fn previous_bits(q: &[Spherical]) -> f64 {
    let mut steps: Vec<i64> =
        q.windows(2).map(|w| (w[1].phi << (FINE - w[1].k)) - (w[0].phi << (FINE - w[0].k))).collect();
    steps.retain(|d| d.abs() < 1 << (FINE - 4));
    steps.sort_unstable();
    let median = steps.get(steps.len() / 2).copied().unwrap_or(0);
    let mut c = Coder::default();
    let mut prev_class = [0u32; 3];
    let (mut r0, mut t0, mut f0) = (0i64, 0i64, 0i64);
    for s in q {
        let d = [s.r - r0, s.theta - to_grid(t0, s.k), s.phi - to_grid(f0 + median, s.k)];
        for a in 0..3 {
            c.code((a, prev_class[a]), d[a]);
            prev_class[a] = class(d[a]);
        }
        (r0, t0, f0) = (s.r, s.theta << (FINE - s.k), s.phi << (FINE - s.k));
    }
    c.bits
}

fn beam_bits(q: &[Spherical]) -> f64 {
    #[derive(Clone, Copy, Default)]
    struct Last {
        r: i64,
        theta: i64,
        phi: i64,
        dphi: i64,
    }
    let mut c = Coder::default();
    let mut prev_class = [0u32; 4];
    let mut last: HashMap<i64, Last> = HashMap::new();
    let mut successor: HashMap<i64, i64> = HashMap::new();
    let mut prev_beam: Option<i64> = None;
    for s in q {
        let (theta, phi) = (s.theta << (FINE - s.k), s.phi << (FINE - s.k));
        let beam = theta >> (FINE - 9);
        let predicted = prev_beam.map_or(0, |p| successor.get(&p).copied().unwrap_or(p));
        if let Some(p) = prev_beam {
            successor.insert(p, beam);
        }
        prev_beam = Some(beam);
        let l = last.get(&beam).copied().unwrap_or_default();
        let d = [beam - predicted, s.r - l.r, s.theta - to_grid(l.theta, s.k), s.phi - to_grid(l.phi + l.dphi, s.k)];
        for a in 0..4 {
            c.code((a, prev_class[a]), d[a]);
            prev_class[a] = class(d[a]);
        }
        let dphi = if l.phi != 0 && (phi - l.phi).abs() < 1 << (FINE - 4) { phi - l.phi } else { l.dphi };
        last.insert(beam, Last { r: s.r, theta, phi, dphi });
    }
    c.bits
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::Path::new(&args[1]);
    let steps: Vec<f64> = args[2].split(',').map(|s| s.parse().unwrap()).collect();
    let mut files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "bin"));
    files.sort();
    println!(
        "| step (m) | `previous` bits per point | `beam` bits per point | better of the two per sweep | D1 PSNR (dB) |"
    );
    println!("|---|---|---|---|---|");
    for step in steps {
        let (mut prev, mut beam, mut best, mut psnr, mut points) = (0.0, 0.0, 0.0, 0.0, 0usize);
        for f in &files {
            let bytes = std::fs::read(f).unwrap();
            let cloud = pct::formats::kitti::read(&bytes, &pct::Budget::new(pct::Limits::default())).unwrap();
            let q: Vec<Spherical> = cloud.positions.iter().map(|&p| quantise(p, step)).collect();
            let rec: Vec<[f64; 3]> = q.iter().map(|s| position(s, step)).collect();
            let (p, b) = (previous_bits(&q), beam_bits(&q));
            prev += p;
            beam += b;
            best += p.min(b);
            psnr += pct::metrics::distortion(&cloud.positions, &rec).d1_psnr(pct::metrics::KITTI_PSNR_PEAK);
            points += cloud.len();
        }
        let n = points as f64;
        println!("| {step} | {:.3} | {:.3} | {:.3} | {:.2} |", prev / n, beam / n, best / n, psnr / files.len() as f64);
    }
}
