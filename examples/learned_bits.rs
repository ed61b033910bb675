//! Where the learned mode's bits go, and what zstd would make of the same integers.
//!
//! Codes every piece of every voxel of 8 or more points (1 x 1 x 10 m voxels from each sweep's
//! minimum) with a model, quantised as `learned_quant` (centre_log2, log_scale_bits, quat_bits,
//! code_bits, at the given grid step), each field kind into its own range-coded stream with the
//! codec's adaptive models, contexts and predictions (spec §8.5.1), and reports bits per piece per field,
//! the total against zstd -19 of the same integers as i16, and the within-piece distortion.
//!
//! cargo run --release --example learned_bits -- models/pct-gin-l9.pctm ../shared/data/kitti/val 0.3 -2,2,3,1

use pct::entropy::{Encoder, IntModel, UIntModel};
use pct::learned::{split, Model, Normalization};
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
    let (cs, ls, qs, ks) =
        (step * (c_log2 as f64).exp2(), (-ls_bits as f32).exp2(), (-q_bits as f32).exp2(), (-code_bits as f32).exp2());

    let names = ["count", "centre", "log_scale", "quaternion", "code"];
    let mut enc: Vec<Encoder> = (0..names.len()).map(|_| Encoder::new()).collect();
    let (mut m_count, mut m_centre, mut m_scale, mut m_quat) =
        (UIntModel::default(), <[[IntModel; 3]; 2]>::default(), <[IntModel; 3]>::default(), <[IntModel; 3]>::default());
    // Per code component, by the piece's point-count class (< 16, < 48, more).
    let mut m_code = vec![IntModel::default(); model.code_len() * 3];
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
            for (i, piece) in
                split::split(v, [0.0; 3], size.map(|s| s as f32), model.max_points()).into_iter().enumerate()
            {
                let pts: Vec<[f32; 3]> = piece.indices.iter().map(|&i| v[i]).collect();
                let (norm, code) = model.encode_voxel(&pts)?;
                let qc = norm.centre.map(|c| (c as f64 / cs).round() as i64);
                let ql = norm.scale.map(|s| (s.ln() / ls).round() as i64);
                let qq = [1, 2, 3].map(|k| (norm.rotation[k] / qs).round() as i64);
                let qk: Vec<i64> = code.iter().map(|c| (c / ks).round() as i64).collect();
                m_count.encode(&mut enc[0], pts.len() as u64 - 1);
                for a in 0..3 {
                    m_centre[usize::from(i > 0)][a].encode(&mut enc[1], qc[a] - prev[a]);
                    m_scale[a].encode(&mut enc[2], ql[a]);
                    m_quat[a].encode(&mut enc[3], qq[a]);
                }
                let class = match pts.len() {
                    0..16 => 0,
                    16..48 => 1,
                    _ => 2,
                };
                for (k, &c) in qk.iter().enumerate() {
                    m_code[k * 3 + class].encode(&mut enc[4], c);
                }
                for x in std::iter::once(pts.len() as i64).chain(qc).chain(ql).chain(qq).chain(qk.iter().copied()) {
                    raw.extend_from_slice(&(x as i16).to_le_bytes());
                }
                (prev, last_z) = (qc, qc[2]);
                let xyz = qq.map(|x| (x as f32 * qs).clamp(-1.0, 1.0));
                let w = (1.0 - xyz.iter().map(|x| x * x).sum::<f32>()).max(0.0).sqrt();
                let dn = Normalization {
                    centre: qc.map(|c| (c as f64 * cs) as f32),
                    scale: ql.map(|l| (l as f32 * ls).exp()),
                    rotation: [w, xyz[0], xyz[1], xyz[2]],
                };
                let dc: Vec<f32> = qk.iter().map(|&c| c as f32 * ks).collect();
                let dec = model.decode_voxel(&dn, &dc, pts.len())?;
                (sse_a, sse_b) = (sse_a + nn_sse(&pts, &dec), sse_b + nn_sse(&dec, &pts));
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
