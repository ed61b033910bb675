//! The codec end to end: round trips, thread independence, attributes, merging.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use super::{decode, encode, merged_positions, DecodeOptions, EncodeError, EncodeOptions};
use crate::cloud::PointCloud;
use crate::container::ATTR_COLOUR;

pub(super) fn sample() -> PointCloud {
    let mut seed = 3u64;
    let mut r = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let positions: Vec<[f64; 3]> = (0..5000).map(|_| [r() * 40.0 - 20.0, r() * 40.0 - 20.0, r() * 3.0]).collect();
    let intensity = Some((0..5000).map(|i| (i % 100) as f32 / 100.0).collect());
    PointCloud {
        positions,
        intensity,
        classification: None,
        returns: None,
        flags: None,
        colour: None,
        ..Default::default()
    }
}

#[test]
fn round_trip_within_half_a_step_and_keeps_every_point() {
    let cloud = sample();
    for step in [0.001, 0.01, 0.1] {
        let opts = EncodeOptions { step, chunk_points: 1000, ..Default::default() };
        let bytes = encode(&cloud, &opts).unwrap();
        let d = decode(&bytes, &DecodeOptions::default()).unwrap();
        let o = d.header.origin;
        let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
        // The decoded points are exactly the input's grid cells, as a multiset.
        let mut want: Vec<_> = cloud.positions.iter().map(cell).collect();
        let mut got: Vec<_> = d.cloud.positions.iter().map(cell).collect();
        want.sort();
        got.sort();
        assert_eq!(want, got, "step {step}");
        // And each cell centre is within step / 2 of its input point.
        for p in &cloud.positions {
            let c = cell(p);
            for a in 0..3 {
                assert!((o[a] + c[a] as f64 * step - p[a]).abs() <= step / 2.0 + 1e-9);
            }
        }
    }
}

#[test]
fn output_is_identical_for_any_thread_count() {
    let cloud = sample();
    let one = encode(&cloud, &EncodeOptions { threads: 1, chunk_points: 700, ..Default::default() }).unwrap();
    let four = encode(&cloud, &EncodeOptions { threads: 4, chunk_points: 700, ..Default::default() }).unwrap();
    assert_eq!(one, four);
    let a = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap();
    let b = decode(&one, &DecodeOptions { threads: 3, ..Default::default() }).unwrap();
    assert_eq!(a.cloud, b.cloud);
}

#[test]
fn empty_cloud_round_trips() {
    let bytes = encode(&PointCloud::default(), &EncodeOptions::default()).unwrap();
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert!(d.cloud.is_empty());
}

#[test]
fn non_finite_is_rejected_with_its_index() {
    let mut cloud = sample();
    cloud.positions[42][1] = f64::NAN;
    let e = encode(&cloud, &EncodeOptions::default()).unwrap_err();
    assert!(e.to_string().contains("point 42"), "{e}");
}

/// `cloud` with its points (and their attributes) in reverse order.
fn reversed(cloud: &PointCloud) -> PointCloud {
    fn rev<T: Clone>(v: &Option<Vec<T>>) -> Option<Vec<T>> {
        v.as_ref().map(|v| v.iter().rev().cloned().collect())
    }
    PointCloud {
        positions: cloud.positions.iter().rev().copied().collect(),
        intensity: rev(&cloud.intensity),
        classification: rev(&cloud.classification),
        returns: rev(&cloud.returns),
        flags: rev(&cloud.flags),
        colour: rev(&cloud.colour),
        las: cloud.las.clone(),
        las_fields: cloud.las_fields.clone().map(|mut f| {
            f.permute(&(0..cloud.len()).rev().collect::<Vec<_>>());
            f
        }),
    }
}

/// A point's grid cell, intensity bits, class, returns, flags and colour.
type PointKey = ([i64; 3], u32, u8, [u8; 2], u8, [u16; 3]);

/// The multiset of the [`PointKey`]s of a cloud's points.
fn cells_and_intensities(cloud: &PointCloud, origin: [f64; 3], step: f64) -> Vec<PointKey> {
    let mut v: Vec<_> = cloud
        .positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c = std::array::from_fn(|a| ((p[a] - origin[a]) / step).round() as i64);
            let class = cloud.classification.as_ref().map_or(0, |v| v[i]);
            let returns = cloud.returns.as_ref().map_or([0; 2], |v| v[i]);
            let flags = cloud.flags.as_ref().map_or(0, |v| v[i]);
            let colour = cloud.colour.as_ref().map_or([0; 3], |v| v[i]);
            (c, cloud.intensity.as_ref().map_or(0, |v| v[i].to_bits()), class, returns, flags, colour)
        })
        .collect();
    v.sort_unstable();
    v
}

/// `cloud` with classes that follow its height (2 ground, 5 vegetation, 6 building), and on
/// every 53rd point an odd one (12 overlap, 200, 0); and returns: the higher the point, the
/// earlier its return, of one to five, with every 31st point's at the extremes 0 and 15.
fn classified(mut cloud: PointCloud) -> PointCloud {
    let returns = cloud.positions.iter().enumerate().map(|(i, p)| {
        let of = 1 + (i % 5) as u8;
        match i {
            _ if i % 31 == 0 => [[0, 0], [15, 15], [0, 15]][i % 3],
            _ => [(of as f64 * (1.0 - p[2] / 3.0)).clamp(1.0, of as f64) as u8, of],
        }
    });
    cloud.returns = Some(returns.collect());
    // Classification flags: mostly none, some withheld (4), now and then any of the four bits.
    let flags = (0..cloud.len()).map(|i| if i % 11 == 0 { (i / 11 % 16) as u8 } else { 4 * (i % 5 == 0) as u8 });
    cloud.flags = Some(flags.collect());
    let classes = cloud.positions.iter().enumerate().map(|(i, p)| match i {
        _ if i % 53 == 0 => [12, 200, 0][i % 3],
        _ if p[2] < 1.0 => 2,
        _ if p[2] < 2.0 => 5,
        _ => 6,
    });
    cloud.classification = Some(classes.collect());
    cloud.colour = Some(coloured(&cloud.positions, 1));
    cloud
}

/// Colours in units of `unit` (1: 16-bit, 257: 8-bit on LAS's scale) that follow the position,
/// with every 37th point at an extreme (black, white, pure red, blue).
fn coloured(positions: &[[f64; 3]], unit: u16) -> Vec<[u16; 3]> {
    let max = u16::MAX / unit;
    let wave = |x: f64| ((x.sin() * 0.5 + 0.5) * max as f64) as u16;
    let extremes = [[0, 0, 0], [max, max, max], [max, 0, 0], [0, 0, max]];
    let colours = positions.iter().enumerate().map(|(i, p)| match i {
        _ if i % 37 == 0 => extremes[i / 37 % 4],
        _ => [wave(p[0] + p[2]), wave(p[1] * 0.7 + p[2]), wave(p[0] * 0.3 - p[1])],
    });
    colours.map(|c| c.map(|v| v * unit)).collect()
}

#[test]
fn odd_voxel_shapes_duplicates_intensity_and_classes_round_trip() {
    let mut cloud = sample();
    // Exact duplicates with their own intensities, and a tight cluster.
    for i in 0..300 {
        cloud.positions.push(cloud.positions[i % 7]);
        cloud.positions.push([1.0 + (i % 3) as f64 * 0.001, 2.0, 0.5]);
        let int = cloud.intensity.as_mut().unwrap();
        int.push((i % 100) as f32 / 100.0);
        int.push(((i * 7) % 100) as f32 / 100.0);
    }
    let cloud = classified(cloud);
    let step = 0.01;
    // Voxels of [1,1,1], [2,1,1], [1000,3,1], [100,100,1000] and [2^20; 3] cells.
    for voxel_size in [[0.01; 3], [0.02, 0.01, 0.01], [10.0, 0.03, 0.01], [1.0, 1.0, 10.0], [10485.76; 3]] {
        let opts = EncodeOptions { step, voxel_size: Some(voxel_size), chunk_points: 900, ..Default::default() };
        let bytes = encode(&cloud, &opts).unwrap();
        let d = decode(&bytes, &DecodeOptions::default()).unwrap();
        assert_eq!(d.cloud.len(), cloud.len(), "voxel {voxel_size:?}");
        let o = d.header.origin;
        assert_eq!(
            cells_and_intensities(&d.cloud, o, step),
            cells_and_intensities(&cloud, o, step),
            "voxel {voxel_size:?}"
        );
    }
}

#[test]
fn a_cells_points_come_in_increasing_intensity_whatever_the_input_order() {
    let cloud = sample();
    // 2 m cells: about six points a cell. Unrefined, so a cell's points decode to one position;
    // fresh contexts (no 1.17 table, spec §8.3.8), so the version is the attributes'.
    let opts =
        EncodeOptions { step: 2.0, refine: None, chunk_points: 700, context_priors: false, ..Default::default() };
    let bytes = encode(&cloud, &opts).unwrap();
    let reversed = reversed(&cloud);
    assert_eq!(encode(&reversed, &opts).unwrap(), bytes, "the file does not depend on the input's order");
    let d = decode(&bytes, &DecodeOptions::default()).unwrap();
    assert!(d.header.intensity_by_cell());
    assert_eq!(d.header.version_minor, 4);
    let (p, int) = (&d.cloud.positions, d.cloud.intensity.as_ref().unwrap());
    let mut continued = 0;
    for i in 1..p.len() {
        if p[i] == p[i - 1] {
            continued += 1;
            assert!(int[i] >= int[i - 1], "point {i}: {} after {} in one cell", int[i], int[i - 1]);
        }
    }
    assert!(continued * 2 > p.len(), "{continued} of {} points continue a cell", p.len());
    let o = d.header.origin;
    assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
    // Bit 2 goes with intensity, merged or not; without intensity the file stays 1.1.
    let header =
        |opts: &EncodeOptions| decode(&encode(&cloud, opts).unwrap(), &DecodeOptions::default()).unwrap().header;
    let merged = header(&EncodeOptions { merge_duplicates: true, ..opts.clone() });
    assert!(merged.intensity_by_cell() && merged.version_minor == 4);
    let plain = header(&EncodeOptions { intensity: false, ..opts.clone() });
    assert!(!plain.intensity_by_cell() && plain.version_minor == 1);
}

/// 2 m cells in 8 x 8 x 10 m voxels, unrefined, with fresh contexts (no 1.17 table, spec
/// §8.3.8): the file's version is its attributes'.
fn attribute_version_opts() -> EncodeOptions {
    EncodeOptions {
        step: 2.0,
        voxel_size: Some([8.0, 8.0, 10.0]),
        refine: None,
        context_priors: false,
        ..Default::default()
    }
}

#[test]
fn classes_and_returns_make_a_1_5_file_unless_dropped_and_follow_intensity_in_a_cell() {
    let cloud = PointCloud { colour: None, ..classified(sample()) };
    let opts = attribute_version_opts();
    let d = decode(&encode(&cloud, &opts).unwrap(), &DecodeOptions::default()).unwrap();
    assert!(d.header.has_classification() && d.header.version_minor == 5);
    let o = d.header.origin;
    assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
    // Within a cell: by intensity, then class.
    let (p, int, class) =
        (&d.cloud.positions, d.cloud.intensity.as_ref().unwrap(), d.cloud.classification.as_ref().unwrap());
    for i in 1..p.len() {
        if p[i] == p[i - 1] {
            assert!((int[i - 1], class[i - 1]) <= (int[i], class[i]), "point {i}");
        }
    }
    // The same cloud in reverse order gives the same file.
    let reversed = reversed(&cloud);
    assert_eq!(encode(&reversed, &opts).unwrap(), encode(&cloud, &opts).unwrap());
    // Classes alone (no intensity), and dropped on request: then the file is what 1.4 made.
    let no_int = decode(
        &encode(&cloud, &EncodeOptions { intensity: false, ..opts.clone() }).unwrap(),
        &DecodeOptions::default(),
    )
    .unwrap();
    assert!(!no_int.header.has_intensity() && no_int.header.version_minor == 5);
    assert_eq!(cells_and_intensities(&no_int.cloud, o, 2.0), {
        let mut c = cloud.clone();
        c.intensity = None;
        cells_and_intensities(&c, o, 2.0)
    });
    let dropped = EncodeOptions { classification: false, returns: false, flags: false, ..opts.clone() };
    let without = PointCloud { classification: None, returns: None, flags: None, ..cloud.clone() };
    assert_eq!(encode(&cloud, &dropped).unwrap(), encode(&without, &opts).unwrap());
    let header = decode(&encode(&cloud, &dropped).unwrap(), &DecodeOptions::default()).unwrap().header;
    assert!(!header.has_classification() && !header.has_returns() && !header.has_flags());
    assert_eq!(header.version_minor, 4);
    // Flags over four bits and returns over 15 have no symbol.
    let mut bad = cloud.clone();
    bad.flags.as_mut().unwrap()[3] = 16;
    let e = encode(&bad, &opts).unwrap_err().to_string();
    assert!(e.contains("point 3: classification flags 0x10"), "{e}");
    let mut bad = cloud.clone();
    bad.returns.as_mut().unwrap()[7] = [16, 16];
    let e = encode(&bad, &opts).unwrap_err().to_string();
    assert!(e.contains("point 7: return 16 of 16 is outside 0..=15"), "{e}");
    // Either alone.
    for (classification, returns, flags) in [(true, false, false), (false, true, false), (false, false, true)] {
        let o = EncodeOptions { classification, returns, flags, ..opts.clone() };
        let d = decode(&encode(&cloud, &o).unwrap(), &DecodeOptions::default()).unwrap();
        let h = &d.header;
        assert_eq!((h.has_classification(), h.has_returns(), h.has_flags()), (classification, returns, flags));
        assert_eq!(d.header.version_minor, 5);
        let mut want = cloud.clone();
        want.classification = want.classification.filter(|_| classification);
        want.returns = want.returns.filter(|_| returns);
        want.flags = want.flags.filter(|_| flags);
        assert_eq!(
            cells_and_intensities(&d.cloud, d.header.origin, 2.0),
            cells_and_intensities(&want, d.header.origin, 2.0)
        );
    }
}

#[test]
fn colours_make_a_1_6_file_unless_dropped_and_8_bit_ones_are_coded_so() {
    let cloud = classified(sample());
    let opts = attribute_version_opts();
    let file = encode(&cloud, &opts).unwrap();
    let d = decode(&file, &DecodeOptions::default()).unwrap();
    assert!(d.header.has_colour() && d.header.version_minor == 6 && d.header.colour_bits == 16);
    let o = d.header.origin;
    assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
    // Input order does not matter (a cell's points are sorted by their values, colour last).
    let reversed = reversed(&cloud);
    assert_eq!(encode(&reversed, &opts).unwrap(), file);
    // Dropped on request, the file is what 1.5 made.
    let without = PointCloud { colour: None, ..cloud.clone() };
    assert_eq!(
        encode(&cloud, &EncodeOptions { colour: false, ..opts.clone() }).unwrap(),
        encode(&without, &opts).unwrap()
    );
    // Colour alone.
    let alone = PointCloud { intensity: None, classification: None, returns: None, flags: None, ..cloud.clone() };
    let d = decode(&encode(&alone, &opts).unwrap(), &DecodeOptions::default()).unwrap();
    assert_eq!(d.header.attributes & !2, ATTR_COLOUR);
    assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&alone, o, 2.0));
    // 8-bit colours (multiples of 257) are coded as 8 bits and come back exactly, in fewer bytes
    // than the same colours one step off the 8-bit grid.
    let eight = PointCloud { colour: Some(coloured(&cloud.positions, 257)), ..alone.clone() };
    let file8 = encode(&eight, &opts).unwrap();
    let d = decode(&file8, &DecodeOptions::default()).unwrap();
    assert_eq!(d.header.colour_bits, 8);
    assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&eight, o, 2.0));
    let mut off = eight.clone();
    off.colour.as_mut().unwrap()[5][1] += 1;
    let file16 = encode(&off, &opts).unwrap();
    assert_eq!(decode(&file16, &DecodeOptions::default()).unwrap().header.colour_bits, 16);
    assert!(file8.len() < file16.len(), "{} against {}", file8.len(), file16.len());
    // With merging a cell keeps its points' mean colour.
    let merged = decode(
        &encode(&eight, &EncodeOptions { merge_duplicates: true, ..opts.clone() }).unwrap(),
        &DecodeOptions::default(),
    )
    .unwrap();
    let mut sums: std::collections::BTreeMap<[i64; 3], ([u64; 3], u64)> = Default::default();
    for (p, c) in eight.positions.iter().zip(eight.colour.as_ref().unwrap()) {
        let e = sums.entry(std::array::from_fn(|a| ((p[a] - o[a]) / 2.0).round() as i64)).or_default();
        (0..3).for_each(|k| e.0[k] += c[k] as u64 / 257);
        e.1 += 1;
    }
    let got: Vec<[u16; 3]> = merged.cloud.colour.clone().unwrap();
    let want: Vec<[u16; 3]> = sums.values().map(|(s, n)| s.map(|v| ((v + n / 2) / n) as u16 * 257)).collect();
    let mut sorted = got.clone();
    sorted.sort();
    let mut want_sorted = want.clone();
    want_sorted.sort();
    assert_eq!(sorted, want_sorted);
}

#[test]
fn merging_keeps_one_point_per_cell_with_the_mean_intensity() {
    let cloud = sample();
    let (step, voxel_size) = (2.0, Some([8.0, 8.0, 10.0]));
    let plain = encode(&cloud, &EncodeOptions { step, voxel_size, chunk_points: 400, ..Default::default() }).unwrap();
    let opts = EncodeOptions { step, voxel_size, chunk_points: 400, merge_duplicates: true, ..Default::default() };
    let merged = encode(&cloud, &opts).unwrap();
    assert_eq!(merged, encode(&cloud, &EncodeOptions { threads: 1, ..opts.clone() }).unwrap());
    let d = decode(&merged, &DecodeOptions::default()).unwrap();
    let o = d.header.origin;
    let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
    let mut want: Vec<[i64; 3]> = cloud.positions.iter().map(cell).collect();
    want.sort_unstable();
    want.dedup();
    let mut got: Vec<[i64; 3]> = d.cloud.positions.iter().map(cell).collect();
    got.sort_unstable();
    assert_eq!(got, want, "one decoded point per occupied input cell");
    assert!(want.len() < cloud.len() / 2, "the sample must have duplicates to merge");
    assert_eq!(merged_positions(&cloud.positions, step).len(), want.len());
    assert!(merged.len() * 2 < plain.len(), "{} vs {} bytes", merged.len(), plain.len());
    // Each kept point carries its cell's mean intensity, up to the intensity quantiser.
    let (ints, got_ints) = (cloud.intensity.as_ref().unwrap(), d.cloud.intensity.as_ref().unwrap());
    let mut sums: std::collections::HashMap<[i64; 3], (f64, f64)> = Default::default();
    for (p, &i) in cloud.positions.iter().zip(ints) {
        let e = sums.entry(cell(p)).or_default();
        *e = (e.0 + i as f64, e.1 + 1.0);
    }
    for (p, &i) in d.cloud.positions.iter().zip(got_ints) {
        let (sum, n) = sums[&cell(p)];
        assert!((i as f64 - sum / n).abs() <= d.header.intensity_step + 1e-6, "{i} vs {}", sum / n);
    }
}

#[test]
fn merging_keeps_each_cells_most_frequent_class_and_returns() {
    let cloud = classified(sample());
    let (step, voxel_size) = (2.0, Some([8.0, 8.0, 10.0]));
    let opts = EncodeOptions { step, voxel_size, merge_duplicates: true, refine: None, ..Default::default() };
    let d = decode(&encode(&cloud, &opts).unwrap(), &DecodeOptions::default()).unwrap();
    let o = d.header.origin;
    let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
    // Classes, and returns as their spec §8.7 symbols.
    let symbol = |r: &[u8; 2]| (r[1] << 4 | r[0]) as usize;
    let input: [Vec<usize>; 3] = [
        cloud.classification.as_ref().unwrap().iter().map(|&c| c as usize).collect(),
        cloud.returns.as_ref().unwrap().iter().map(symbol).collect(),
        cloud.flags.as_ref().unwrap().iter().map(|&f| f as usize).collect(),
    ];
    let output: [Vec<usize>; 3] = [
        d.cloud.classification.as_ref().unwrap().iter().map(|&c| c as usize).collect(),
        d.cloud.returns.as_ref().unwrap().iter().map(symbol).collect(),
        d.cloud.flags.as_ref().unwrap().iter().map(|&f| f as usize).collect(),
    ];
    for (input, output) in input.iter().zip(&output) {
        let mut votes: std::collections::HashMap<[i64; 3], [u32; 256]> = Default::default();
        for (p, &c) in cloud.positions.iter().zip(input) {
            votes.entry(cell(p)).or_insert([0; 256])[c] += 1;
        }
        let mut mixed = 0;
        for (p, &c) in d.cloud.positions.iter().zip(output) {
            let v = &votes[&cell(p)];
            let best = (0..256).max_by_key(|&k| (v[k], std::cmp::Reverse(k))).unwrap();
            assert_eq!(c, best, "cell {:?}", cell(p));
            mixed += (v.iter().filter(|&&n| n > 0).count() > 1) as usize;
        }
        assert!(mixed > 10, "only {mixed} cells hold more than one value");
    }
}

#[test]
fn options_within_a_version_make_files_of_that_version_or_older() {
    use crate::container::version::{features_allowed, NEWEST_MINOR};
    let cloud = classified(sample());
    let mut seen = Vec::new();
    for max in 1..=NEWEST_MINOR {
        for opts in [
            EncodeOptions { step: 0.2, ..Default::default() },
            EncodeOptions { step: 2.0, merge_duplicates: true, ..Default::default() },
        ] {
            let opts = opts.within(features_allowed(max));
            let d = decode(&encode(&cloud, &opts).unwrap(), &DecodeOptions::default()).unwrap();
            assert!(d.header.version_minor <= max, "1.{} for --max-version 1.{max}", d.header.version_minor);
            assert_eq!(d.cloud.colour.is_some(), max >= 6, "1.{max}");
            assert_eq!(d.cloud.classification.is_some(), max >= 5, "1.{max}");
            seen.push(d.header.version_minor);
        }
    }
    assert!(seen.contains(&1) && seen.contains(&6), "{seen:?}");
}

#[test]
fn a_huge_extent_is_said_in_scientific_notation() {
    let e = EncodeError::TooLarge { axis: 'x', extent: 3.3627e302, step: 0.01, max_cells: 1_677_721_600 };
    let m = e.to_string();
    assert!(m.contains("spans 3.363e302 m on axis x") && m.len() < 200, "{m}");
    let e = EncodeError::TooLarge { axis: 'y', extent: 20_000_000.25, step: 0.01, max_cells: 1_677_721_600 };
    assert!(e.to_string().contains("spans 2.000e7 m"), "{e}");
    let e = EncodeError::TooLarge { axis: 'z', extent: 1234.56, step: 0.0001, max_cells: 2_000_000 };
    assert!(e.to_string().contains("spans 1234.6 m"), "{e}");
}
