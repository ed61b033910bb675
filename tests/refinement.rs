//! The refinement filter (spec §10.1) end to end on a real sweep: the encoder names it when it
//! helps, decoding moves each direct point by at most half a cell and brings the cloud closer to
//! the input, a filter the decoder does not know is ignored, and the bytes do not depend on the
//! thread count.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::{self, TAG_DENSITY, TAG_REFINE};
use pct::formats::{read, Format};
use pct::metrics::distortion;
use pct::{Budget, Limits, PointCloud};

fn sample() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/ouster-os0-32.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

/// Without the density table (spec §10.3), which the density tests below turn on, and on the grid
/// (a file without a filter would otherwise be coded in scan order where that is smaller, spec
/// §8.10, and have no cells to refine).
fn opts(step: f64, merge: bool, refine: Option<u8>) -> EncodeOptions {
    let chunk_points = 8192;
    EncodeOptions {
        step,
        merge_duplicates: merge,
        refine,
        chunk_points,
        density: false,
        scan: false,
        // Fresh direct contexts (no 1.17 table, spec §8.3.8): the versions are the refinement's.
        context_priors: false,
        ..Default::default()
    }
}

#[test]
fn refinement_moves_points_within_their_cells_and_closer_to_the_input() {
    let cloud = sample();
    // Measured on this sweep (chunks of about 8192 points), D1 error refined / centres: filter 1
    // x 0.88 at 10 cm, x 0.84 merged at 20 cm (at 40 cm it gains under the encoder's 5 % and is
    // not named); filter 2 x 0.72, x 0.71, x 0.88; filter 3, which also spreads duplicates,
    // x 0.58, x 0.71, x 0.45.
    let all = &[(0.1, false), (0.2, true), (0.4, false)][..];
    for (id, bound, cases) in [(1, 0.92, &all[..2]), (2, 0.9, all), (3, 0.8, all)] {
        for &(step, merge) in cases {
            let refined = encode(&cloud, &opts(step, merge, Some(id))).unwrap();
            let plain = encode(&cloud, &opts(step, merge, None)).unwrap();
            let budget = Budget::new(Limits::default());
            assert_eq!(container::parse(&refined, &budget).unwrap().refine, Some(id), "step {step}");
            assert_eq!(container::parse(&plain, &budget).unwrap().refine, None);
            // The filter costs 33 bytes (its section) and nothing in the chunks.
            assert_eq!(refined.len(), plain.len() + 33, "step {step}");
            let (r, p) = (
                decode(&refined, &DecodeOptions::default()).unwrap(),
                decode(&plain, &DecodeOptions::default()).unwrap(),
            );
            // A file without rfin is a 1.1 file, or a 1.4 one for its intensities by cell (§8.4).
            let base = if p.header.intensity_by_cell() { 4 } else { 1 };
            assert_eq!(p.header.version_minor, base);
            assert_eq!(r.header.version_minor, base.max(2));
            assert_eq!(r.cloud.len(), p.cloud.len());
            // Half a cell of offset, and filter 3's square of half side 0.3 in a tilted plane.
            let reach = if id == 3 { 0.5 + 0.3 * 2f64.sqrt() } else { 0.5 };
            let mut moved = 0;
            for (a, b) in r.cloud.positions.iter().zip(&p.cloud.positions) {
                assert!((0..3).all(|k| (a[k] - b[k]).abs() <= step * reach + 1e-9), "{a:?} vs centre {b:?}");
                moved += (a != b) as usize;
            }
            assert!(moved * 2 > r.cloud.len(), "step {step}: only {moved} points moved");
            let (dr, dp) =
                (distortion(&cloud.positions, &r.cloud.positions), distortion(&cloud.positions, &p.cloud.positions));
            assert!(dr.d1_mse() < bound * dp.d1_mse(), "filter {id}, step {step}: refined {dr:?}, centres {dp:?}");
        }
    }
}

#[test]
fn no_filter_where_it_gains_little() {
    // At 1 cm the cells of a sweep hold single points with few neighbours: the filter would cut the
    // error by under 5 %, so the file names none and decodes at full speed.
    let bytes = encode(&sample(), &opts(0.01, false, Some(2))).unwrap();
    let file = container::parse(&bytes, &Budget::new(Limits::default())).unwrap();
    assert_eq!(file.refine, None);
    assert_eq!(file.header.version_minor, if file.header.intensity_by_cell() { 4 } else { 1 });
}

#[test]
fn an_unknown_filter_is_ignored() {
    let cloud = sample();
    let refined = encode(&cloud, &opts(0.2, false, Some(2))).unwrap();
    let plain = decode(&encode(&cloud, &opts(0.2, false, None)).unwrap(), &DecodeOptions::default()).unwrap();
    // The rfin section follows the header (no LASM here); name filter 200 and fix its CRCs.
    let at = container::raw::FILE_HEADER_SIZE;
    assert_eq!(refined[at..at + 4], TAG_REFINE);
    let mut future = refined.clone();
    future[at + 32] = 200;
    let crc = crc32fast::hash(&future[at + 32..at + 33]);
    future[at + 24..at + 28].copy_from_slice(&crc.to_le_bytes());
    let crc = crc32fast::hash(&future[at..at + 28]);
    future[at + 28..at + 32].copy_from_slice(&crc.to_le_bytes());
    let d = decode(&future, &DecodeOptions::default()).unwrap();
    assert_eq!(d.cloud.positions, plain.cloud.positions, "points at their cells' centres");
}

#[test]
fn refined_files_do_not_depend_on_threads() {
    let cloud = sample();
    let one = encode(&cloud, &EncodeOptions { threads: 1, chunk_points: 2000, ..opts(0.1, false, Some(2)) }).unwrap();
    let two = encode(&cloud, &EncodeOptions { threads: 2, chunk_points: 2000, ..opts(0.1, false, Some(2)) }).unwrap();
    assert!(one == two);
    let d1 = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap();
    let d2 = decode(&one, &DecodeOptions { threads: 2, ..Default::default() }).unwrap();
    assert_eq!(d1.cloud.positions, d2.cloud.positions);
}

/// Spec §10.1's filter 1: the weights of the table, by offset.
fn linear_table() -> std::collections::HashMap<[i64; 3], [i64; 3]> {
    let table = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/spec/tables/rfin-1.txt")).unwrap();
    let mut w = std::collections::HashMap::new();
    for line in table.lines().filter(|l| !l.starts_with('#')) {
        let v: Vec<i64> = line.split_whitespace().map(|t| t.parse().unwrap()).collect();
        w.insert([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
    }
    assert_eq!(w.len(), 125);
    w
}

/// Spec §10.1's filter 2: the table's blocks of rows, each a Vec of rows.
fn mlp_table() -> Vec<Vec<Vec<f32>>> {
    let table = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/spec/tables/rfin-2.txt")).unwrap();
    let mut lines = table.lines().filter(|l| !l.starts_with('#'));
    let head: Vec<usize> = lines.next().unwrap().split_whitespace().skip(1).map(|t| t.parse().unwrap()).collect();
    let rows: Vec<Vec<f32>> = lines.map(|l| l.split_whitespace().map(|t| t.parse().unwrap()).collect()).collect();
    let (h1, h2) = (head[1], head[2]);
    assert_eq!(rows.len(), 125 + h1 + 1 + h2 + 1);
    vec![rows[..125].to_vec(), rows[125..126 + h1].to_vec(), rows[126 + h1..].to_vec()]
}

/// The offset of a cell with the occupied neighbour offsets `nb` (increasing row order), as the
/// spec's text computes it.
fn spec_offset(
    id: u8,
    nb: &[[i64; 3]],
    w: &std::collections::HashMap<[i64; 3], [i64; 3]>,
    t: &[Vec<Vec<f32>>],
) -> [i64; 3] {
    let row = |d: &[i64; 3]| (((d[2] + 2) * 5 + d[1] + 2) * 5 + d[0] + 2) as usize;
    if id == 1 {
        let mut s = w[&[0, 0, 0]];
        for d in nb {
            (0..3).for_each(|a| s[a] += w[d][a]);
        }
        return s.map(|v| v.clamp(-32768, 32768));
    }
    let mut h1 = t[0][62].clone();
    for d in nb {
        for (j, v) in h1.iter_mut().enumerate() {
            *v += t[0][row(d)][j];
        }
    }
    let (l2, l3) = (&t[1], &t[2]);
    let mut h2 = l2[l2.len() - 1].clone();
    for (i, x) in h1.iter().enumerate().filter(|(_, &x)| x > 0.0) {
        for (j, v) in h2.iter_mut().enumerate() {
            *v += x * l2[i][j];
        }
    }
    let mut o = l3[l3.len() - 1].clone();
    for (i, x) in h2.iter().enumerate().filter(|(_, &x)| x > 0.0) {
        for (a, v) in o.iter_mut().enumerate() {
            *v += x * l3[i][a];
        }
    }
    std::array::from_fn(|a| (o[a].clamp(-0.5, 0.5) * 65536.0).round() as i64)
}

/// Filter 3's plane (spec §10.1) for a cell with occupied neighbour offsets `nb`: its basis (u, v).
fn spec_plane(nb: &[[i64; 3]]) -> Option<([f64; 3], [f64; 3])> {
    let normals: [[i64; 3]; 13] = [
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 1, 0],
        [1, -1, 0],
        [1, 0, 1],
        [1, 0, -1],
        [0, 1, 1],
        [0, 1, -1],
        [1, 1, 1],
        [1, 1, -1],
        [1, -1, 1],
        [-1, 1, 1],
    ];
    let mut d = nb.to_vec();
    d.push([0, 0, 0]);
    let n = d.len() as i64;
    if n < 3 {
        return None;
    }
    // Least (n Σ (c·d)² − (Σ c·d)²) / |c|², compared exactly; the first such candidate.
    let score = |c: &[i64; 3]| {
        let dots: Vec<i64> = d.iter().map(|p| c[0] * p[0] + c[1] * p[1] + c[2] * p[2]).collect();
        let s: i64 = dots.iter().sum();
        let q: i64 = dots.iter().map(|x| x * x).sum();
        (n * q - s * s, c.iter().map(|x| x * x).sum::<i64>())
    };
    let best = (0..13).fold(0, |b, i| {
        let (sb, si) = (score(&normals[b]), score(&normals[i]));
        if si.0 * sb.1 < sb.0 * si.1 {
            i
        } else {
            b
        }
    });
    let unit = |a: [f64; 3]| {
        let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        [a[0] / l, a[1] / l, a[2] / l]
    };
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let nn = unit(normals[best].map(|x| x as f64));
    let e = if nn[0].abs() < 0.5 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let u = unit(cross(nn, e));
    Some((u, cross(nn, u)))
}

/// The grid cells of unrefined points: their coordinates are origin + q * step exactly (§10), so q
/// comes back by rounding.
fn spec_cells(points: &[[f64; 3]], h: &container::Header) -> Vec<[i64; 3]> {
    points.iter().map(|p| std::array::from_fn(|a| ((p[a] - h.origin[a]) / h.step).round() as i64)).collect()
}

/// Spec §10.1's N(q): the offsets of the occupied cells around `c`, in increasing row order.
fn spec_neighbours(cells: &std::collections::HashSet<[i64; 3]>, c: &[i64; 3]) -> Vec<[i64; 3]> {
    let mut nb = Vec::new();
    for dz in -2..=2 {
        for dy in -2..=2 {
            for dx in -2..=2 {
                if (dx, dy, dz) != (0, 0, 0) && cells.contains(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                    nb.push([dx, dy, dz]);
                }
            }
        }
    }
    nb
}

/// Spec §10.1: the j-th of a cell's n points, for cell `c` with offset `s`, spread over `plane`
/// (when it has one) on the lattice of half side `half`.
fn spec_point(
    h: &container::Header,
    c: &[i64; 3],
    s: &[i64; 3],
    plane: Option<([f64; 3], [f64; 3])>,
    (j, n): (u64, u64),
    half: f64,
) -> [f64; 3] {
    match plane {
        None => std::array::from_fn(|a| h.origin[a] + (c[a] as f64 + s[a] as f64 / 65536.0) * h.step),
        Some((u, v)) => {
            let x = half * (2.0 * (j as f64 + 0.5) / n as f64 - 1.0);
            let tt = j as f64 * 0.6180339887498949;
            let y = half * (2.0 * (tt - tt.floor()) - 1.0);
            std::array::from_fn(|a| {
                let mut cc = c[a] as f64 + s[a] as f64 / 65536.0;
                cc += x * u[a];
                cc += y * v[a];
                h.origin[a] + cc * h.step
            })
        }
    }
}

/// Spec §10.1 written out the slow way (a hash set, all 124 offsets, the tables read from the
/// spec's text) must give the decoder's coordinates bit for bit, for every filter.
#[test]
fn decoder_matches_the_spec_text_bit_for_bit() {
    let cloud = sample();
    let (w, t) = (linear_table(), mlp_table());
    for id in [1u8, 2, 3] {
        // Filter 3 spreads duplicates, so keep them.
        let merge = id != 3;
        let o = EncodeOptions { chunk_points: 1000, voxel_size: Some([2.0, 2.0, 10.0]), ..opts(0.2, merge, Some(id)) };
        let refined = encode(&cloud, &o).unwrap();
        let plain =
            decode(&encode(&cloud, &EncodeOptions { refine: None, ..o }).unwrap(), &DecodeOptions::default()).unwrap();
        let r = decode(&refined, &DecodeOptions::default()).unwrap();
        let h = &plain.header;
        let file = container::parse(&refined, &Budget::new(Limits::default())).unwrap();
        assert_eq!(file.refine, Some(id));
        assert!(file.chunks.len() > 3, "several chunks, so their independence is exercised");
        let mut start = 0;
        // Cache by neighbourhood: the MLP by hand is slow in a debug build.
        let mut memo = std::collections::HashMap::new();
        for chunk in &file.chunks {
            let end = start + chunk.entry.point_count as usize;
            let q = spec_cells(&plain.cloud.positions[start..end], h);
            let cells: std::collections::HashSet<[i64; 3]> = q.iter().copied().collect();
            for (k, c) in q.iter().enumerate() {
                let nb = spec_neighbours(&cells, c);
                let s = *memo.entry(nb.clone()).or_insert_with(|| spec_offset(id.min(2), &nb, &w, &t));
                // The run of equal cells this point is in: its index j and length n (§8.3.6 order).
                let j = q[..k].iter().rev().take_while(|x| *x == c).count() as u64;
                let n = j + q[k..].iter().take_while(|x| *x == c).count() as u64;
                let plane = (id == 3 && n >= 2).then(|| spec_plane(&nb)).flatten();
                let want = spec_point(h, c, &s, plane, (j, n), 0.3);
                assert_eq!(r.cloud.positions[start + k], want, "filter {id}, chunk point {k}, cell {c:?}");
            }
            start = end;
        }
    }
}

#[test]
fn a_density_table_gives_merged_cells_the_points_they_merged() {
    let cloud = sample();
    // D1 error against one point a cell, measured x 0.74 / x 0.56 at 20 / 40 cm.
    for (step, bound) in [(0.2, 0.88), (0.4, 0.7)] {
        let with = EncodeOptions { density: true, ..opts(step, true, Some(3)) };
        let bytes = encode(&cloud, &with).unwrap();
        assert!(bytes == encode(&cloud, &EncodeOptions { threads: 1, ..with.clone() }).unwrap());
        let without = encode(&cloud, &opts(step, true, Some(3))).unwrap();
        let file = container::parse(&bytes, &Budget::new(Limits::default())).unwrap();
        let table = file.density.clone().expect("a dens section");
        // The sensor, or near it (the centre that predicts the counts best, spec §10.3).
        assert!(table.centre[0].hypot(table.centre[1]) < 5.0, "{:?}", table.centre);
        assert!(table.counts.iter().all(|&c| c >= 1) && table.counts.iter().any(|&c| c > 1));
        // 1.3 for the table, or 1.4 for the intensities (spec §8.4).
        assert_eq!(file.header.version_minor, if file.header.intensity_by_cell() { 4 } else { 3 });
        assert!(file.sections.iter().any(|s| s.0 == TAG_DENSITY));
        // The table is the file's only difference: a section of 32 + 27 + n bytes.
        assert_eq!(bytes.len(), without.len() + 32 + 27 + table.counts.len(), "step {step}");
        assert_eq!(table.half_side, 20);
        let (d, one) =
            (decode(&bytes, &DecodeOptions::default()).unwrap(), decode(&without, &DecodeOptions::default()).unwrap());
        assert_eq!(d.header.point_count, one.header.point_count);
        assert_eq!(one.cloud.len() as u64, one.header.point_count);
        // About as many points as the input (measured: 0.96 / 0.99 at 20 / 40 cm), where one a
        // cell keeps under half.
        let ratio = d.cloud.len() as f64 / cloud.len() as f64;
        assert!((0.8..1.2).contains(&ratio), "step {step}: {ratio}");
        assert!(one.cloud.len() * 2 < cloud.len());
        assert_eq!(d.cloud.intensity.as_ref().map(Vec::len), Some(d.cloud.len()));
        let (dd, d1) =
            (distortion(&cloud.positions, &d.cloud.positions), distortion(&cloud.positions, &one.cloud.positions));
        assert!(dd.d1_mse() < bound * d1.d1_mse(), "step {step}: {dd:?} vs {d1:?}");
        let two = decode(&bytes, &DecodeOptions { threads: 2, ..Default::default() }).unwrap();
        assert_eq!(two.cloud, d.cloud);
        // Without refinement the table does not apply: one point a cell at its centre.
        let plain = decode(&bytes, &DecodeOptions { skip_refinement: true, ..Default::default() }).unwrap();
        assert_eq!(plain.cloud.len() as u64, plain.header.point_count);
    }
    // Not with a filter that does not spread, nor without merging.
    for o in [
        EncodeOptions { density: true, ..opts(0.2, true, Some(2)) },
        EncodeOptions { density: true, ..opts(0.2, false, Some(3)) },
    ] {
        let file = encode(&cloud, &o).unwrap();
        assert!(container::parse(&file, &Budget::new(Limits::default())).unwrap().density.is_none());
    }
}

/// Spec §10.3 written out the slow way must give the decoder's points and intensities bit for bit.
#[test]
fn decoder_matches_the_density_spec_text_bit_for_bit() {
    let cloud = sample();
    let (w, t) = (linear_table(), mlp_table());
    let o = EncodeOptions {
        chunk_points: 500,
        voxel_size: Some([2.0, 2.0, 10.0]),
        density: true,
        ..opts(0.3, true, Some(3))
    };
    let bytes = encode(&cloud, &o).unwrap();
    let file = container::parse(&bytes, &Budget::new(Limits::default())).unwrap();
    let table = file.density.clone().unwrap();
    assert!(file.chunks.len() > 3);
    let plain = decode(&bytes, &DecodeOptions { skip_refinement: true, ..Default::default() }).unwrap();
    let got = decode(&bytes, &DecodeOptions::default()).unwrap();
    let h = &plain.header;
    let centre: [i64; 3] = std::array::from_fn(|a| ((table.centre[a] - h.origin[a]) / h.step).round() as i64);
    let (mut start, mut out, mut out_int) = (0, Vec::new(), Vec::new());
    let ints = plain.cloud.intensity.as_ref().unwrap();
    for chunk in &file.chunks {
        let end = start + chunk.entry.point_count as usize;
        let q = spec_cells(&plain.cloud.positions[start..end], h);
        let cells: std::collections::HashSet<[i64; 3]> = q.iter().copied().collect();
        assert_eq!(cells.len(), q.len(), "merged: one point a cell");
        for (k, c) in q.iter().enumerate() {
            let nb = spec_neighbours(&cells, c);
            let s = spec_offset(2, &nb, &w, &t);
            let d: u128 =
                (0..3).map(|a| ((c[a] - centre[a]) as i128 * (c[a] - centre[a]) as i128) as u128).sum::<u128>().max(1);
            let b = 128 - d.leading_zeros() as usize;
            let bin = 2 * (b - 1) + if b >= 2 { ((d >> (b - 2)) & 1) as usize } else { 0 };
            let n = table.counts[bin.min(table.counts.len() - 1)].max(1) as u64;
            let plane = if n >= 2 { spec_plane(&nb) } else { None };
            for j in 0..n {
                let p = spec_point(h, c, &s, plane, (j, n), table.half_side as f64 / 100.0);
                out.push(p);
                out_int.push(ints[start + k]);
            }
        }
        start = end;
    }
    assert!(out.len() > 2 * plain.cloud.len(), "the table adds points: {} from {}", out.len(), plain.cloud.len());
    assert_eq!(got.cloud.positions.len(), out.len());
    for (i, (g, w)) in got.cloud.positions.iter().zip(&out).enumerate() {
        assert_eq!(g, w, "point {i}");
    }
    assert_eq!(got.cloud.intensity.as_ref().unwrap(), &out_int);
}

#[test]
fn a_sweep_moved_out_of_its_sensor_frame_keeps_its_density_table() {
    // In a map frame the sensor is not at the origin: the encoder measures ranges from the
    // centre that predicts the counts best (spec §10.3, informative), here the densest cells'.
    let cloud = sample();
    let mut moved = cloud.clone();
    moved.positions.iter_mut().for_each(|p| *p = [p[0] + 350.0, p[1] - 120.0, p[2] + 4.0]);
    let o = EncodeOptions { density: true, ..opts(0.2, true, Some(3)) };
    let (here, there) = (encode(&cloud, &o).unwrap(), encode(&moved, &o).unwrap());
    let centre = |b: &[u8]| container::parse(b, &Budget::new(Limits::default())).unwrap().density.unwrap().centre;
    // Within a few metres of the sensor, horizontally (here or the densest cells' centroid).
    let near = |c: [f64; 3], x: f64, y: f64| ((c[0] - x).powi(2) + (c[1] - y).powi(2)).sqrt() < 5.0;
    assert!(near(centre(&here), 0.0, 0.0), "{:?}", centre(&here));
    assert!(near(centre(&there), 350.0, -120.0), "{:?}", centre(&there));
    let psnr = |c: &PointCloud, b: &[u8]| {
        distortion(&c.positions, &decode(b, &DecodeOptions::default()).unwrap().cloud.positions).d1_psnr(59.7)
    };
    let (a, b) = (psnr(&cloud, &here), psnr(&moved, &there));
    assert!((a - b).abs() < 0.3, "{a} dB in the sensor frame, {b} dB moved");
}
