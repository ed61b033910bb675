//! Writes ring-major sweeps (KITTI `.bin`, the Ouster samples) again in the orders other sensors
//! and drivers write (spec §8.10.1): column after column (each column's beams in ring order,
//! each ring's shots at their own azimuth, as a staggered sensor fires them), the same with a
//! tenth of the returns dropped at random, with every ring's points doubled as a dual-return
//! sensor writes them, the column-major sweep in a vehicle frame (the sensor 1.5 m ahead and 2 m
//! up), and shuffled (no order at all). For measuring scan order with `pct-eval`.
//!
//! cargo run --release --example scan_orders -- OUT_DIR INPUT.bin...

use std::f64::consts::PI;
use std::io::Write;

/// Shots a turn: an HDL-64E at 10 Hz.
const COLUMNS: f64 = 2083.0;

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (out, inputs) = args.split_first().expect("usage: scan_orders OUT_DIR INPUT.bin...");
    for kind in ["columns", "dropped", "dual", "vehicle", "shuffled"] {
        std::fs::create_dir_all(format!("{out}/{kind}"))?;
    }
    for input in inputs {
        let bytes = std::fs::read(input)?;
        let points: Vec<[f32; 4]> = bytes
            .chunks_exact(16)
            .map(|c| std::array::from_fn(|i| f32::from_le_bytes([c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]])))
            .collect();
        // A ring ends where the azimuth wraps round.
        let azimuth = |p: &[f32; 4]| (p[1] as f64).atan2(p[0] as f64);
        let mut ring = 0u32;
        let mut keyed: Vec<(i64, u32, usize)> = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            if i > 0 && (azimuth(p) - azimuth(&points[i - 1])).abs() > PI {
                ring += 1;
            }
            keyed.push((((azimuth(p) + PI) / (2.0 * PI) * COLUMNS).floor() as i64, ring, i));
        }
        // Column after column, from the first point's column round (a driver starts anywhere).
        let first = keyed.first().map_or(0, |k| k.0);
        keyed.sort_by_key(|&(c, r, i)| ((first - c).rem_euclid(COLUMNS as i64), r, i));
        let columns: Vec<[f32; 4]> = keyed.iter().map(|k| points[k.2]).collect();
        let name = std::path::Path::new(input).file_name().map_or(input.clone(), |n| n.to_string_lossy().to_string());
        let mut seed = 0x9e3779b97f4a7c15u64 ^ points.len() as u64;
        let mut random = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            seed >> 33
        };
        let dropped: Vec<[f32; 4]> = columns.iter().copied().filter(|_| random() % 10 != 0).collect();
        let dual: Vec<[f32; 4]> = columns.iter().flat_map(|&p| [p, p]).collect();
        let vehicle: Vec<[f32; 4]> = columns.iter().map(|p| [p[0] + 1.5, p[1], p[2] + 2.0, p[3]]).collect();
        let mut shuffled = points.clone();
        for i in (1..shuffled.len()).rev() {
            shuffled.swap(i, random() as usize % (i + 1));
        }
        for (kind, cloud) in [
            ("columns", &columns),
            ("dropped", &dropped),
            ("dual", &dual),
            ("vehicle", &vehicle),
            ("shuffled", &shuffled),
        ] {
            let mut f = std::fs::File::create(format!("{out}/{kind}/{name}"))?;
            for p in cloud {
                for v in p {
                    f.write_all(&v.to_le_bytes())?;
                }
            }
        }
    }
    Ok(())
}
