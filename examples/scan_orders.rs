//! Writes sweeps in their sensor's frame (KITTI `.bin`, the Ouster samples, a PLY or PCD sweep)
//! again in the orders and frames other sensors and drivers write (spec §8.10.1), as KITTI `.bin`
//! files `OUT_DIR/KIND/NAME.bin`, for measuring scan order with `pct-eval`:
//!
//! - `columns`: column after column (each column's beams in ring order, each ring's shots at their
//!   own azimuth);
//! - `dropped`: the same with a tenth of the returns dropped at random;
//! - `pandar64`: column after column with 15 % of the returns dropped at random, in a frame 1 m
//!   from the sensor and turned 25° about z (a Pandar64's files as issue 20 describes them);
//! - `staggered`: a VLP-32C's firing: each column's beams in an order that jumps between low and
//!   high elevations (rings 0, R/2, 1, R/2 + 1, ...), each beam's shots at an azimuth offset of its
//!   own (-3°, -1°, 1°, 3° by firing slot), so that consecutive points jump in both angles;
//! - `dual`: column after column, every return twice (a dual-return sensor's adjacent pairs);
//! - `vehicle`: column after column in a vehicle frame (the sensor 1.5 m ahead and 2 m up);
//! - `map`: column after column in a map frame (turned 37° about z, 250 m away);
//! - `shuffled`: the input's points in random order (no order at all).
//!
//! A ring is a run of the input between wraps of its azimuth where the input is ring-major (KITTI),
//! else a peak of its elevations (the encoder's beams about the origin: a column-major input).
//!
//! cargo run --release --example scan_orders -- OUT_DIR INPUT...

use std::f64::consts::PI;
use std::io::Write;

use pct::codec::scan::sensor;
use pct::formats::{self, Format};
use pct::{Budget, Limits};

const KINDS: [&str; 8] = ["columns", "dropped", "pandar64", "staggered", "dual", "vehicle", "map", "shuffled"];

/// A point of the input: position, intensity (0 when it has none), ring and azimuth (radians).
#[derive(Clone, Copy)]
struct Shot {
    p: [f64; 3],
    intensity: f32,
    ring: usize,
    azimuth: f64,
}

/// The input's rings: runs between wraps of the azimuth where there are more than 8 of them, else
/// the encoder's beams about the origin numbered by elevation.
fn rings(positions: &[[f64; 3]]) -> (Vec<usize>, usize) {
    let azimuth = |p: &[f64; 3]| p[1].atan2(p[0]);
    let wraps = positions.windows(2).filter(|w| (azimuth(&w[1]) - azimuth(&w[0])).abs() > PI).count();
    if wraps > 8 {
        let mut ring = 0;
        let rings = (0..positions.len())
            .map(|i| {
                if i > 0 && (azimuth(&positions[i]) - azimuth(&positions[i - 1])).abs() > PI {
                    ring += 1;
                }
                ring
            })
            .collect();
        return (rings, ring + 1);
    }
    let Some(beams) = sensor::find(positions, [0.0; 3]) else {
        return (vec![0; positions.len()], 1);
    };
    let mut by_elevation: Vec<usize> = (0..beams.elevations.len()).collect();
    by_elevation.sort_by_key(|&b| beams.elevations[b]);
    let mut rank = vec![0; by_elevation.len()];
    by_elevation.iter().enumerate().for_each(|(r, &b)| rank[b] = r);
    (beams.beam_of.iter().map(|&b| rank[b as usize]).collect(), by_elevation.len())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (out, inputs) = args.split_first().ok_or("usage: scan_orders OUT_DIR INPUT...")?;
    for kind in KINDS {
        std::fs::create_dir_all(format!("{out}/{kind}"))?;
    }
    for input in inputs {
        let path = std::path::Path::new(input);
        let bytes = std::fs::read(path)?;
        let format = Format::detect(path, &bytes).ok_or_else(|| format!("{input}: unknown format"))?;
        let cloud = formats::read(&bytes, format, &Budget::new(Limits::default()))?;
        let (ring_of, ring_count) = rings(&cloud.positions);
        let shots: Vec<Shot> = (0..cloud.len())
            .map(|i| {
                let p = cloud.positions[i];
                let intensity = cloud.intensity.as_ref().map_or(0.0, |v| v[i]);
                Shot { p, intensity, ring: ring_of[i], azimuth: p[1].atan2(p[0]) }
            })
            .collect();
        // Shots a turn: the upper quartile of the rings' points (a ring the elevations merge with
        // its neighbour has more).
        let mut per_ring = vec![0usize; ring_count];
        shots.iter().for_each(|s| per_ring[s.ring] += 1);
        per_ring.sort_unstable();
        let columns = per_ring[ring_count * 3 / 4].max(1) as f64;
        // Column after column, from the first point's column round (a driver starts anywhere),
        // each column's shots by `slot` (ring, or firing slot); a beam's shots lie `offset`
        // (radians) ahead of its column.
        let column_major = |slot: &dyn Fn(usize) -> usize, offset: &dyn Fn(usize) -> f64| -> Vec<Shot> {
            let column = |s: &Shot| ((s.azimuth - offset(s.ring) + 3.0 * PI) / (2.0 * PI) * columns).floor() as i64;
            let first = shots.first().map_or(0, column);
            let mut keyed: Vec<(i64, usize, usize)> = shots
                .iter()
                .enumerate()
                .map(|(i, s)| ((first - column(s)).rem_euclid(columns as i64), slot(s.ring), i))
                .collect();
            keyed.sort_unstable();
            keyed.iter().map(|k| shots[k.2]).collect()
        };
        let by_ring = column_major(&|r| r, &|_| 0.0);
        // Staggered firing: slot 2i is ring i, slot 2i + 1 ring R/2 + i.
        let half = ring_count.div_ceil(2);
        let slot = |r: usize| if r < half { 2 * r } else { 2 * (r - half) + 1 };
        let staggered = column_major(&slot, &|r| ((slot(r) % 4) as f64 - 1.5) * 2f64.to_radians());
        let mut seed = 0x9e3779b97f4a7c15u64 ^ cloud.len() as u64;
        let mut random = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            seed >> 33
        };
        let moved = |shots: &[Shot], yaw: f64, offset: [f64; 3]| -> Vec<Shot> {
            let (s, c) = yaw.to_radians().sin_cos();
            let turn =
                |p: [f64; 3]| [c * p[0] - s * p[1] + offset[0], s * p[0] + c * p[1] + offset[1], p[2] + offset[2]];
            shots.iter().map(|&x| Shot { p: turn(x.p), ..x }).collect()
        };
        let dropped: Vec<Shot> = by_ring.iter().copied().filter(|_| random() % 10 != 0).collect();
        let kept: Vec<Shot> = by_ring.iter().copied().filter(|_| random() % 20 >= 3).collect();
        let pandar64 = moved(&kept, 25.0, [0.8, -0.6, 0.3]);
        let dual: Vec<Shot> = by_ring.iter().flat_map(|&p| [p, p]).collect();
        let vehicle = moved(&by_ring, 0.0, [1.5, 0.0, 2.0]);
        let map = moved(&by_ring, 37.0, [250.0, -130.0, 15.0]);
        let mut shuffled = shots.clone();
        for i in (1..shuffled.len()).rev() {
            shuffled.swap(i, random() as usize % (i + 1));
        }
        let name = path.file_stem().map_or(input.clone(), |n| n.to_string_lossy().to_string());
        let clouds = [&by_ring, &dropped, &pandar64, &staggered, &dual, &vehicle, &map, &shuffled];
        for (kind, cloud) in KINDS.iter().zip(clouds) {
            let mut f = std::io::BufWriter::new(std::fs::File::create(format!("{out}/{kind}/{name}.bin"))?);
            for s in cloud.iter() {
                for v in [s.p[0] as f32, s.p[1] as f32, s.p[2] as f32, s.intensity] {
                    f.write_all(&v.to_le_bytes())?;
                }
            }
            f.flush()?;
        }
        eprintln!("{input}: {} points, {ring_count} rings, {columns} shots a turn", cloud.len());
    }
    Ok(())
}
