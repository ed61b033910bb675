//! Where the learned mode's bits go, and what zstd would make of the same integers.
//!
//! Codes every piece of every voxel of 8 or more points (1 x 1 x 10 m voxels from each sweep's
//! minimum) with a model, quantised as `learned_quant` (centre_log2, log_scale_bits, quat_bits,
//! code_bits, at the given grid step), each field kind into its own range-coded stream with the
//! codec's adaptive models, contexts and predictions (spec §8.5.1), and reports bits per piece per field,
//! the total against zstd -19 of the same integers as i16, and the within-piece distortion.
//!
//! cargo run --release --example learned_bits -- models/pct-gin-l9.pctm ../shared/data/kitti/val 0.3 -2,2,3,1

use pct::codec::learned::{analyse, code_class, CODE_CLASSES};
use pct::container::LearnedQuant;
use pct::entropy::{Encoder, IntModel, UIntModel};
use pct::learned::Model;
use std::collections::BTreeMap;

fn nn_sse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let d2 = |p: &[f32; 3], q: &[f32; 3]| (0..3).map(|k| ((p[k] - q[k]) as f64).powi(2)).sum::<f64>();
    a.iter().map(|p| b.iter().map(|q| d2(p, q)).fold(f64::INFINITY, f64::min)).sum()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, model, dir, step, quant] = &args[..] else {
        return Err(
            "usage: learned_bits MODEL.pctm SWEEP_DIR STEP centre_log2,log_scale_bits,quat_bits,code_bits".into()
        );
    };
    let model = Model::from_bytes(&std::fs::read(model)?)?;
    let step: f64 = step.parse()?;
    let q: Vec<i32> = quant.split(',').map(str::parse).collect::<Result<_, _>>()?;
    let [c_log2, ls_bits, q_bits, code_bits] = q[..] else { return Err("learned_quant takes four numbers".into()) };
    let quant = LearnedQuant {
        centre_log2: c_log2.try_into()?,
        log_scale_bits: ls_bits.try_into()?,
        quat_bits: q_bits.try_into()?,
        code_bits: code_bits.try_into()?,
    };

    let names = ["count", "centre", "log_scale", "quaternion", "code"];
    let mut enc: Vec<Encoder> = (0..names.len()).map(|_| Encoder::new()).collect();
    let (mut m_count, mut m_centre, mut m_scale, mut m_quat) =
        (UIntModel::default(), <[[IntModel; 3]; 2]>::default(), <[IntModel; 3]>::default(), <[IntModel; 3]>::default());
    let mut m_code = vec![IntModel::default(); model.code_len() * CODE_CLASSES];
    let mut raw = Vec::new();
    let (mut pieces, mut points, mut sse_a, mut sse_b) = (0usize, 0usize, 0f64, 0f64);
    let mut files: Vec<_> = std::fs::read_dir(dir)?.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>()?;
    files.sort();
    for f in &files {
        let cloud = pct::formats::kitti::read(&std::fs::read(f)?, &pct::Budget::new(pct::Limits::default()))?;
        let min = [0, 1, 2].map(|k| cloud.positions.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min));
        let size = [1.0f64, 1.0, 10.0];
        let mut voxels: BTreeMap<[i64; 3], Vec<[f32; 3]>> = BTreeMap::new();
        for p in &cloud.positions {
            let key = [0, 1, 2].map(|k| ((p[k] - min[k]) / size[k]).floor() as i64);
            let local = [0, 1, 2].map(|k| (p[k] - min[k] - key[k] as f64 * size[k]) as f32);
            voxels.entry(key).or_default().push(local);
        }
        let mut last_z = 0i64;
        for v in voxels.values().filter(|v| v.len() >= 8) {
            let mut prev = [0, 0, last_z];
            let analysed =
                analyse(&model, v, size.map(|s| s as f32), step, &quant).ok_or("the model failed on a voxel")?;
            for (i, piece) in analysed.iter().enumerate() {
                let p = &piece.quant;
                m_count.encode(&mut enc[0], p.count as u64 - 1);
                for a in 0..3 {
                    m_centre[usize::from(i > 0)][a].encode(&mut enc[1], p.centre[a] - prev[a]);
                    m_scale[a].encode(&mut enc[2], p.log_scale[a]);
                    m_quat[a].encode(&mut enc[3], p.quat[a]);
                }
                for (k, &c) in p.code.iter().enumerate() {
                    m_code[k * CODE_CLASSES + code_class(p.count)].encode(&mut enc[4], c);
                }
                let fields = [p.count as i64].into_iter().chain(p.centre).chain(p.log_scale).chain(p.quat);
                for x in fields.chain(p.code.iter().copied()) {
                    raw.extend_from_slice(&(x as i16).to_le_bytes());
                }
                (prev, last_z) = (p.centre, p.centre[2]);
                let pts: Vec<[f32; 3]> = piece.indices.iter().map(|&i| v[i]).collect();
                (sse_a, sse_b) = (sse_a + nn_sse(&pts, &piece.decoded), sse_b + nn_sse(&piece.decoded, &pts));
                (pieces, points) = (pieces + 1, points + pts.len());
            }
        }
    }
    let per_piece = |bits: f64| bits / pieces.max(1) as f64;
    println!("{} sweeps, {pieces} pieces, {:.1} points per piece", files.len(), points as f64 / pieces.max(1) as f64);
    let mut total = 0.0;
    for (name, e) in names.iter().zip(enc) {
        let bits = e.finish().len() as f64 * 8.0;
        total += bits;
        println!("  {name:<10} {:6.1} bits/piece", per_piece(bits));
    }
    let zstd = zstd::bulk::compress(&raw, 19)?.len() as f64 * 8.0;
    println!("  total      {:6.1} bits/piece ({:.3} bits per learned point); zstd -19 of the same integers as i16: {:.1} bits/piece", per_piece(total), total / points.max(1) as f64, per_piece(zstd));
    let (a, b) = (sse_a / points.max(1) as f64, sse_b / points.max(1) as f64);
    println!(
        "  within-piece MSE orig->rec {a:.4e} m², rec->orig {b:.4e} m², D1 {:.2} dB",
        10.0 * (3.0 * 59.7f64.powi(2) / a.max(b)).log10()
    );
    Ok(())
}
