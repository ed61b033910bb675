//! Structured round trip: points made from the input bytes -> encode -> decode; without the
//! refinement filter every point must come back within half a step, as the same multiset of grid
//! cells (spec §10), or with merged duplicates as the same set of cells, one point each; with it
//! (spec §10.1), each point within half a step of its cell's centre (filter 3: 0.92 step), and with
//! a density table (spec §10.3) each added point near a coded cell. Intensities, classes, returns,
//! flags and colours come back with their cells (spec §8.4, §8.6 - §8.9). A file the encoder wrote
//! in scan order (spec §8.10) has the input's points (in order, or in the sensor's order), each
//! within 0.87 step, and ring filter 1 moves each within its cell (§10.5); with merged duplicates
//! (1.18) its coded points are some of the input's, and a density table adds copies of them.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::PointCloud;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    // Byte 0 picks the step, bytes 1-2 the voxel size (and byte 2 merging), then 7 bytes per point.
    let step: f64 = [0.001, 0.01, 0.05, 0.1, 0.37][data[0] as usize % 5];
    let voxel: f64 = [step, 0.05, 1.0, 3.3, 16.0][data[1] as usize % 5].max(step);
    let voxel_z: f64 = [voxel, 10.0, step][data[2] as usize % 3].max(step);
    let merge_duplicates = (data[2] / 3) % 2 == 1;
    let classes = (data[2] / 6) % 2 == 1;
    let refine = [None, Some(1), Some(2), Some(3)][(data[1] / 5) as usize % 4];
    let mut positions = Vec::new();
    let mut intensity = Vec::new();
    let mut classification = Vec::new();
    let mut returns = Vec::new();
    for p in data[3..].chunks_exact(7) {
        let c = |i: usize| i16::from_le_bytes([p[2 * i], p[2 * i + 1]]) as f64 * 0.0123;
        positions.push([c(0), c(1), c(2)]);
        intensity.push(p[6] as f32);
        // A few classes, partly independent of the intensity, and now and then any byte.
        classification.push(if p[0] == 0xff { p[6] } else { (p[6] >> 5) ^ (p[0] & 3) });
        // Returns 0..=15 of 0..=15, mostly small.
        returns.push(if p[1] == 0xff { [p[6] & 15, p[6] >> 4] } else { [p[2] & 3, (p[2] >> 2 & 3) + (p[2] & 3)] });
    }
    let classification = classes.then_some(classification);
    let returns = ((data[2] / 12) % 2 == 1).then_some(returns);
    // Classification flags with the classes: mostly clear.
    let flags = classes.then(|| data[3..].chunks_exact(7).map(|p| if p[3] > 0xf0 { p[3] & 15 } else { 0 }).collect());
    let has_flags = classes;
    let has_returns = returns.is_some();
    // Colours: 8-bit ones (multiples of 257, coded in 8 bits), any 16-bit ones, or none.
    let colour = match (data[0] / 5) % 3 {
        0 => None,
        1 => Some(data[3..].chunks_exact(7).map(|p| [p[0], p[1], p[6]].map(|v| u16::from(v) * 257)).collect()),
        _ => Some(
            data[3..]
                .chunks_exact(7)
                .map(|p| {
                    [u16::from_le_bytes([p[0], p[3]]), u16::from(p[1]) << 8 | u16::from(p[6]), u16::from(p[4]) * 3]
                })
                .collect(),
        ),
    };
    let has_colour = colour.is_some();
    let cloud = PointCloud { positions, intensity: Some(intensity), classification, returns, flags, colour, ..PointCloud::default() };
    let opts = EncodeOptions {
        step,
        voxel_size: Some([voxel, voxel, voxel_z]),
        chunk_points: 1 + data[0] as usize,
        threads: 1,
        merge_duplicates,
        refine,
        ..Default::default()
    };
    let Ok(bytes) = encode(&cloud, &opts) else { return };
    let d = decode(&bytes, &DecodeOptions { threads: 1, skip_refinement: true, ..Default::default() })
        .expect("decode of our own encoding");
    let refined = decode(&bytes, &DecodeOptions { threads: 1, ..Default::default() }).expect("refined decode");
    if d.header.is_scan() {
        // Spec §8.10, §10.4: the input's points, each within 0.87 step, with its intensity: in the
        // input's order (partition 1) or in the sensor's (partition 3, §8.10.3). Ring filter 1
        // (§10.5) moves each within its cell: within 0.87 step of where §10.4 puts it.
        assert!(!classes && !has_returns && !has_colour);
        let within = |p: &[f64; 3], q: &[f64; 3]| {
            (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt() <= step * 0.75f64.sqrt() + 1e-9
        };
        if merge_duplicates {
            // Spec §10.3 (1.18): the coded points (the table skipped with the refinement) are
            // input points' within 0.87 step, at most the input's; the table adds copies, which ring
            // filter 1 moves within their cells.
            assert_eq!(d.cloud.len() as u64, d.header.point_count);
            assert!(d.cloud.len() <= cloud.len() && refined.cloud.len() >= d.cloud.len());
            assert!(refined.cloud.len() <= 255 * d.cloud.len());
            assert_eq!(refined.cloud.intensity.as_ref().map(|v| v.len()), Some(refined.cloud.len()));
            for q in &d.cloud.positions {
                assert!(cloud.positions.iter().any(|p| within(p, q)), "{q:?} is no input point's");
            }
            let twice = |p: &[f64; 3], q: &[f64; 3]| {
                (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt() <= 2.0 * step * 0.75f64.sqrt() + 1e-9
            };
            for r in &refined.cloud.positions {
                assert!(cloud.positions.iter().any(|p| twice(p, r)), "{r:?} is no input point's");
            }
            return;
        }
        assert_eq!(d.cloud.len(), cloud.len());
        assert_eq!(refined.cloud.len(), d.cloud.len());
        for (q, r) in d.cloud.positions.iter().zip(&refined.cloud.positions) {
            assert!(within(q, r), "{q:?} -> refined {r:?}");
        }
        if d.header.partition == pct::container::PARTITION_SCAN {
            for (p, q) in cloud.positions.iter().zip(&d.cloud.positions) {
                assert!(within(p, q), "{p:?} -> {q:?}");
            }
            assert_eq!(d.cloud.intensity, cloud.intensity, "integer intensities are lossless, in order");
        } else {
            for q in &d.cloud.positions {
                assert!(cloud.positions.iter().any(|p| within(p, q)), "{q:?} is no input point's");
            }
            let sorted = |v: &Option<Vec<f32>>| {
                let mut v: Vec<u32> = v.iter().flatten().map(|&x| x as u32).collect();
                v.sort_unstable();
                v
            };
            assert_eq!(sorted(&d.cloud.intensity), sorted(&cloud.intensity), "the same intensities");
        }
        return;
    }
    let o = d.header.origin;
    let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
    let dense = pct::container::parse(&bytes, &pct::Budget::new(pct::Limits::default())).unwrap().density.is_some();
    assert_eq!(refined.cloud.intensity.as_ref().map(|v| v.len()), Some(refined.cloud.len()));
    assert_eq!(refined.cloud.classification.as_ref().map(|v| v.len()), classes.then_some(refined.cloud.len()));
    assert_eq!(refined.cloud.returns.as_ref().map(|v| v.len()), has_returns.then_some(refined.cloud.len()));
    assert_eq!(refined.cloud.flags.as_ref().map(|v| v.len()), has_flags.then_some(refined.cloud.len()));
    assert_eq!(refined.cloud.colour.as_ref().map(|v| v.len()), has_colour.then_some(refined.cloud.len()));
    if dense {
        // Spec §10.3 (merged cells, filter 3): each cell's points, then the ones the table adds,
        // all spread within 0.92 step of the cell's centre, so within one cell of a coded one.
        assert!(merge_duplicates && refine == Some(3));
        assert!(refined.cloud.len() >= d.cloud.len() && refined.cloud.len() <= 255 * d.cloud.len());
        let coded: std::collections::HashSet<[i64; 3]> = d.cloud.positions.iter().map(cell).collect();
        for r in &refined.cloud.positions {
            let c = cell(r);
            let near = (0..27).any(|k| {
                let d = [k % 3 - 1, k / 3 % 3 - 1, k / 9 - 1];
                coded.contains(&[c[0] + d[0], c[1] + d[1], c[2] + d[2]])
            });
            assert!(near, "{r:?} is not near a coded cell");
        }
    } else {
        assert_eq!(refined.cloud.len(), d.cloud.len());
        // Half a cell of offset; filter 3 also spreads duplicates over a square of half side 0.3.
        let reach = if refine == Some(3) { 0.5 + 0.3 * 2f64.sqrt() } else { 0.5 };
        for (r, c) in refined.cloud.positions.iter().zip(&d.cloud.positions) {
            assert!((0..3).all(|a| (r[a] - c[a]).abs() <= step * (reach + 1e-9)), "{r:?} from centre {c:?}");
        }
    }
    let mut want: Vec<_> = cloud.positions.iter().map(cell).collect();
    let mut got: Vec<_> = d.cloud.positions.iter().map(cell).collect();
    want.sort();
    got.sort();
    if merge_duplicates {
        want.dedup();
        assert_eq!(want, got, "one point per occupied cell");
        assert_eq!(d.cloud.intensity.map(|v| v.len()), Some(got.len()));
        assert_eq!(d.cloud.classification.map(|v| v.len()), classes.then_some(got.len()));
        assert_eq!(d.cloud.returns.map(|v| v.len()), has_returns.then_some(got.len()));
        assert_eq!(d.cloud.flags.map(|v| v.len()), has_flags.then_some(got.len()));
        assert_eq!(d.cloud.colour.map(|v| v.len()), has_colour.then_some(got.len()));
        return;
    }
    assert_eq!(d.cloud.len(), cloud.len());
    assert_eq!(want, got);
    // Integer intensities and classes are lossless, each with its cell (spec §8.4 reorders a
    // cell's points).
    type Key = ([i64; 3], u32, u8, [u8; 2], u8, [u16; 3]);
    let points = |c: &PointCloud| -> Vec<Key> {
        let class = |i: usize| c.classification.as_ref().map_or(0, |v| v[i]);
        let int = |i: usize| c.intensity.as_ref().map_or(0, |v| v[i] as u32);
        let ret = |i: usize| c.returns.as_ref().map_or([0; 2], |v| v[i]);
        let flags = |i: usize| c.flags.as_ref().map_or(0, |v| v[i]);
        let rgb = |i: usize| c.colour.as_ref().map_or([0; 3], |v| v[i]);
        let mut v: Vec<_> = c
            .positions
            .iter()
            .enumerate()
            .map(|(i, p)| (cell(p), int(i), class(i), ret(i), flags(i), rgb(i)))
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        points(&cloud),
        points(&d.cloud),
        "intensities, classes, returns, flags and colours are lossless, with their cells"
    );
});
