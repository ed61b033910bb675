//! The reference encoder's model of a spinning sensor (spec §8.10.1, informative): its beams,
//! found as the peaks of a histogram of the points' elevations about the sweep's centre, and the
//! order they fire in, found from which beam follows which in the file.

use super::beams::MAX_BEAMS;
use super::FINE_BITS;

/// Histogram bins of elevation: 2^-12 rad (0.014°), finer than any sensor's beam spacing.
const BIN_BITS: u32 = 12;
/// A peak stays a beam of its own when the histogram between it and its neighbour falls below
/// this fraction of the smaller of the two.
const VALLEY: f64 = 0.5;

/// Two beams that share fewer than this fraction of the smaller one's shots are one beam.
const SHARED_SHOTS: f64 = 0.1;
/// A beam's peak is at least this fraction of its neighbours'.
const MIN_PEAK: f64 = 0.2;

/// The beams of a sweep: each beam's elevation in units of 2^-24 rad, in firing order, and each
/// point's beam.
#[derive(Debug, Clone, PartialEq)]
pub struct Beams {
    pub elevations: Vec<i64>,
    /// The azimuth between a beam's shots, in units of 2^-24 rad: the median over the points of
    /// the difference to their beam's previous shot, of those under 0.02 rad and not zero.
    pub azimuth_step: i64,
    pub beam_of: Vec<u16>,
}

/// The beams of the points at `positions` about `centre`; `None` when the elevations show no more
/// than [`MAX_BEAMS`] peaks (no spinning sensor's rings: then the lag layout is all there is).
pub fn find(positions: &[[f64; 3]], centre: [f64; 3]) -> Option<Beams> {
    // Each point's elevation, and its weight: far points weigh more (a beam that does not start
    // at the centre spreads its near points' elevations). One pass, the horizontal distance
    // computed once for both.
    let (theta, weight): (Vec<f64>, Vec<u32>) = positions
        .iter()
        .map(|p| {
            let v = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            let rho = v[0].hypot(v[1]);
            (v[2].atan2(rho), rho.hypot(v[2]).clamp(1.0, 32.0).round() as u32)
        })
        .unzip();
    let unit = (1u64 << BIN_BITS) as f64;
    let offset = (std::f64::consts::FRAC_PI_2 * unit).ceil() as i64;
    let bins = 2 * offset as usize + 1;
    let bin = |t: f64| ((t * unit).round() as i64 + offset).clamp(0, bins as i64 - 1) as usize;
    let mut counts = vec![0u32; bins];
    theta.iter().zip(&weight).for_each(|(&t, &w)| counts[bin(t)] += w);
    // Smoothed over three bins, so that a beam split over two bins is one peak.
    let smooth: Vec<u32> = (0..bins)
        .map(|i| {
            let at = |j: usize| counts.get(j).copied().unwrap_or(0);
            at(i.wrapping_sub(1)) + 2 * at(i) + at(i + 1)
        })
        .collect();
    // Local maxima, left to right; one with no clear valley between it and the last kept peak
    // merges with it (the larger stays). Each kept peak carries the valley below it.
    let mut kept: Vec<(usize, u32)> = Vec::new();
    let mut valley = u32::MAX;
    for i in 0..bins {
        valley = valley.min(smooth[i]);
        let (l, r) = (if i > 0 { smooth[i - 1] } else { 0 }, smooth.get(i + 1).copied().unwrap_or(0));
        if smooth[i] < 4 || smooth[i] <= l || smooth[i] < r {
            continue;
        }
        let mut keep = true;
        while let Some(&(top, below)) = kept.last() {
            if (valley as f64) <= VALLEY * smooth[top].min(smooth[i]) as f64 {
                break;
            }
            if smooth[top] >= smooth[i] {
                keep = false;
                break;
            }
            kept.pop();
            valley = valley.min(below);
        }
        if keep {
            kept.push((i, valley));
            valley = u32::MAX;
        }
    }
    // A peak much lower than a neighbour is that beam's near points (a beam that does not start at
    // the centre spreads their elevations), not a beam: the lowest such goes first.
    let mut peaks: Vec<usize> = kept.iter().map(|k| k.0).collect();
    loop {
        let weak = (0..peaks.len())
            .filter(|&i| {
                let neighbour =
                    [i.wrapping_sub(1), i + 1].iter().filter_map(|&j| peaks.get(j)).map(|&p| smooth[p]).max();
                neighbour.is_some_and(|h| (smooth[peaks[i]] as f64) < MIN_PEAK * h as f64)
            })
            .min_by_key(|&i| smooth[peaks[i]]);
        match weak {
            Some(i) => {
                peaks.remove(i);
            }
            None => break,
        }
    }
    if peaks.is_empty() || peaks.len() > MAX_BEAMS {
        return None;
    }
    // Each beam owns the bins from the lowest point of the valley below its peak.
    let bounds: Vec<usize> =
        peaks.windows(2).map(|w| (w[0]..=w[1]).min_by_key(|&i| smooth[i]).unwrap_or(w[0])).collect();
    let mut by_elevation: Vec<usize> = theta.iter().map(|&t| bounds.partition_point(|&b| b < bin(t))).collect();
    let azimuth: Vec<f64> = positions.iter().map(|p| (p[1] - centre[1]).atan2(p[0] - centre[0])).collect();
    let step = azimuth_step(&azimuth, &by_elevation, peaks.len());
    let count = merge_exclusive(&mut by_elevation, peaks.len(), &azimuth, step);
    let range: Vec<f64> =
        positions.iter().map(|p| (p[0] - centre[0]).hypot(p[1] - centre[1]).hypot(p[2] - centre[2])).collect();
    for _ in 0..OFFSET_ROUNDS {
        reassign(&theta, &range, &mut by_elevation, count);
    }
    let step = azimuth_step(&azimuth, &by_elevation, count);
    let order = firing_order(&by_elevation, count);
    let mut rank = vec![0u16; count];
    for (i, &b) in order.iter().enumerate() {
        rank[b] = i as u16;
    }
    let mut sums = vec![(0.0, 0u64); count];
    for (&t, &b) in theta.iter().zip(&by_elevation) {
        sums[b].0 += t;
        sums[b].1 += 1;
    }
    let fine = (1u64 << FINE_BITS) as f64;
    let elevations = order
        .iter()
        .map(|&b| {
            let (sum, n) = sums[b];
            if n > 0 {
                (sum / n as f64 * fine).round() as i64
            } else {
                0
            }
        })
        .collect();
    let azimuth_step = (step * fine).round() as i64;
    Some(Beams { elevations, azimuth_step, beam_of: by_elevation.iter().map(|&b| rank[b]).collect() })
}

/// Rounds of fitting each beam's offset and moving points to the beam that fits them best.
const OFFSET_ROUNDS: usize = 3;
/// Nearer than this (metres), a point's elevation is fitted as if it were this far.
const NEAR: f64 = 0.5;

/// Fits each beam's elevation about the centre as `a + c / r` (least squares over its points, `r`
/// their range: a beam that starts `c` metres above or below the centre, as an HDL-64E's do), then
/// moves each point to the beam of the neighbours by elevation (numbered by elevation) whose fit
/// is nearest its elevation.
fn reassign(theta: &[f64], range: &[f64], beam_of: &mut [usize], beams: usize) {
    // Per beam: n, Σx, Σx², Σθ, Σxθ, x = 1 / r.
    let mut sums = vec![[0.0f64; 5]; beams];
    for ((&t, &r), &b) in theta.iter().zip(range).zip(beam_of.iter()) {
        let x = 1.0 / r.max(NEAR);
        let s = &mut sums[b];
        *s = [s[0] + 1.0, s[1] + x, s[2] + x * x, s[3] + t, s[4] + x * t];
    }
    let fits: Vec<Option<(f64, f64)>> = sums
        .iter()
        .map(|&[n, sx, sxx, st, sxt]| {
            if n == 0.0 {
                return None;
            }
            let var = n * sxx - sx * sx;
            // Too little spread of 1 / r to fit an offset: the mean elevation.
            if var <= 1e-9 * n * n {
                return Some((st / n, 0.0));
            }
            let c = (n * sxt - sx * st) / var;
            Some(((st - c * sx) / n, c))
        })
        .collect();
    for ((&t, &r), b) in theta.iter().zip(range).zip(beam_of.iter_mut()) {
        let x = 1.0 / r.max(NEAR);
        let error = |k: usize| fits[k].map_or(f64::INFINITY, |(a, c)| (t - a - c * x).abs());
        *b = (b.saturating_sub(2)..(*b + 3).min(beams)).min_by(|&i, &j| error(i).total_cmp(&error(j))).unwrap_or(*b);
    }
}

/// The azimuth between a beam's shots (radians): the median over the points of the difference to
/// their beam's previous point, of those under 0.02 rad and not zero (a second return).
fn azimuth_step(azimuth: &[f64], beam_of: &[usize], beams: usize) -> f64 {
    let mut last = vec![None; beams];
    let mut deltas = Vec::with_capacity(azimuth.len());
    for (&a, &b) in azimuth.iter().zip(beam_of) {
        if let Some(prev) = last[b].replace(a) {
            let d: f64 = a - prev;
            if d != 0.0 && d.abs() < 0.02 {
                deltas.push(d);
            }
        }
    }
    let mid = deltas.len() / 2;
    match deltas.is_empty() {
        true => 0.0,
        false => *deltas.select_nth_unstable_by(mid, f64::total_cmp).1,
    }
}

/// Merges neighbouring beams (numbered by elevation) that are one beam split in two: a beam fires
/// once a shot, so two beams whose points share under [`SHARED_SHOTS`] of the smaller's azimuth
/// bins (one shot step wide) take turns, as the near and far points of a beam that does not start
/// at the centre do. Returns the new number of beams, `beam_of` renumbered by elevation.
fn merge_exclusive(beam_of: &mut [usize], beams: usize, azimuth: &[f64], step: f64) -> usize {
    if step == 0.0 {
        return beams;
    }
    let mut shots: Vec<Vec<i64>> = vec![Vec::new(); beams];
    for (&a, &b) in azimuth.iter().zip(beam_of.iter()) {
        shots[b].push((a / step.abs()).round() as i64);
    }
    shots.iter_mut().for_each(|v| {
        v.sort_unstable();
        v.dedup();
    });
    let shared = |a: &[i64], b: &[i64]| {
        let (mut i, mut j, mut n) = (0, 0, 0);
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => (i, j, n) = (i + 1, j + 1, n + 1),
            }
        }
        n
    };
    // Each group: the beams merged into it and their shots, in elevation order.
    let mut groups: Vec<(Vec<usize>, Vec<i64>)> = shots.into_iter().enumerate().map(|(b, v)| (vec![b], v)).collect();
    let mut i = 0;
    while i + 1 < groups.len() {
        let (a, b) = (&groups[i].1, &groups[i + 1].1);
        if (shared(a, b) as f64) < SHARED_SHOTS * a.len().min(b.len()) as f64 {
            let (members, more) = groups.remove(i + 1);
            let group = &mut groups[i];
            group.0.extend(members);
            group.1.extend(more);
            group.1.sort_unstable();
            group.1.dedup();
        } else {
            i += 1;
        }
    }
    let mut label = vec![0; beams];
    for (g, (members, _)) in groups.iter().enumerate() {
        members.iter().for_each(|&b| label[b] = g);
    }
    beam_of.iter_mut().for_each(|b| *b = label[*b]);
    groups.len()
}

/// The beams (numbered by elevation) in the order they fire: from the first point's beam, each
/// next the one that most often follows it in the file, of those not yet taken (the lowest not
/// yet taken when none follows it).
fn firing_order(beam_of: &[usize], beams: usize) -> Vec<usize> {
    let mut follows = vec![0u32; beams * beams];
    for w in beam_of.windows(2).filter(|w| w[0] != w[1]) {
        follows[w[0] * beams + w[1]] += 1;
    }
    let mut taken = vec![false; beams];
    let mut order = Vec::with_capacity(beams);
    let mut current = beam_of.first().copied().unwrap_or(0);
    for _ in 0..beams {
        taken[current] = true;
        order.push(current);
        let next = (0..beams).filter(|&b| !taken[b]).max_by_key(|&b| (follows[current * beams + b], beams - b));
        match next {
            Some(b) => current = b,
            None => break,
        }
    }
    order
}

impl Beams {
    /// The sensor's order of the points at `positions` (spec §8.10.3, informative): beam after
    /// beam from the lowest elevation up, each beam's shots by azimuth about `centre` from -π (a
    /// second return at the same azimuth after the first, then by input order), as a ring-major
    /// sweep is written. Returns each place's input point.
    pub fn sensor_order(&self, positions: &[[f64; 3]], centre: [f64; 3]) -> Vec<usize> {
        let mut by_elevation: Vec<usize> = (0..self.elevations.len()).collect();
        by_elevation.sort_by_key(|&b| (self.elevations[b], b));
        let mut rank = vec![0u16; by_elevation.len()];
        by_elevation.iter().enumerate().for_each(|(r, &b)| rank[b] = r as u16);
        let mut keyed: Vec<(u16, f64, usize)> = positions
            .iter()
            .zip(&self.beam_of)
            .enumerate()
            .map(|(i, (p, &b))| (rank[b as usize], (p[1] - centre[1]).atan2(p[0] - centre[0]), i))
            .collect();
        keyed.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
        keyed.into_iter().map(|k| k.2).collect()
    }

    /// The same beams with the points in `order` (each place's point of `self`).
    pub fn permuted(&self, order: &[usize]) -> Beams {
        Beams { beam_of: order.iter().map(|&i| self.beam_of[i]).collect(), ..self.clone() }
    }

    /// The beams of the chunk of points `s..e`.
    pub fn chunk(&self, s: usize, e: usize) -> super::ChunkBeams<'_> {
        super::ChunkBeams {
            elevations: &self.elevations,
            azimuth_step: self.azimuth_step,
            beam_of: &self.beam_of[s..e],
        }
    }
}

/// Rounds of the column fit, each keeping the pairs that fit the last round's axis.
const COLUMN_ROUNDS: usize = 4;
/// A pair of points closer than this (metres, across) tells no line: a second return, or a
/// near pair whose line is the noise's.
const COLUMN_MIN_SPAN: f64 = 0.05;
/// The column fit is kept where the median pair misses its axis by at most this (metres).
pub const COLUMN_FIT_MAX: f64 = 0.25;

/// The sensor's vertical axis (x, y) for a sweep written column after column (spec §8.10.1,
/// informative): the beams of one column fire at one azimuth, so the line through two
/// consecutive points seen from above passes through the axis. Fitted by least squares over
/// the consecutive pairs, each round keeping those within three times the median distance of the
/// last round's axis (a pair across two columns, or from a firing offset, misses it). Returns the
/// axis and the median distance of the kept pairs to it (metres); `None` where too few pairs
/// tell a line.
pub fn column_axis(positions: &[[f64; 3]]) -> Option<([f64; 2], f64)> {
    // Each pair's line as a unit normal n and n · a: the axis c has n · c = n · a.
    let lines: Vec<([f64; 2], f64)> = positions
        .windows(2)
        .filter_map(|w| {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let span = dx.hypot(dy);
            (span >= COLUMN_MIN_SPAN).then(|| {
                let n = [-dy / span, dx / span];
                (n, n[0] * a[0] + n[1] * a[1])
            })
        })
        .collect();
    let mut kept: Vec<&([f64; 2], f64)> = lines.iter().collect();
    let mut fit = None;
    for _ in 0..COLUMN_ROUNDS {
        if kept.len() < 64 {
            return None;
        }
        let (mut m, mut v) = ([0.0f64; 3], [0.0f64; 2]);
        for (n, d) in &kept {
            m[0] += n[0] * n[0];
            m[1] += n[0] * n[1];
            m[2] += n[1] * n[1];
            v[0] += n[0] * d;
            v[1] += n[1] * d;
        }
        let det = m[0] * m[2] - m[1] * m[1];
        // Lines all of about one direction tell no point.
        if det <= 1e-6 * (m[0] + m[2]).powi(2) {
            return None;
        }
        let c = [(m[2] * v[0] - m[1] * v[1]) / det, (m[0] * v[1] - m[1] * v[0]) / det];
        let miss = |(n, d): &([f64; 2], f64)| (n[0] * c[0] + n[1] * c[1] - d).abs();
        let mut misses: Vec<f64> = lines.iter().map(miss).collect();
        let half = misses.len() / 2;
        let median = *misses.select_nth_unstable_by(half, f64::total_cmp).1;
        kept = lines.iter().filter(|l| miss(l) <= 3.0 * median).collect();
        let mut kept_misses: Vec<f64> = kept.iter().map(|l| miss(l)).collect();
        let half = kept_misses.len() / 2;
        let kept_median =
            (!kept_misses.is_empty()).then(|| *kept_misses.select_nth_unstable_by(half, f64::total_cmp).1);
        fit = kept_median.map(|m| (c, m));
    }
    fit
}
