//! Scan chunks (spec §8.10, partition 1): a sweep's points in the order its sensor measured them,
//! each in spherical coordinates about a centre the chunk names (where the sensor was) and
//! predicted from the same beam's previous shot, as G-PCC's predictive geometry does: a spinning
//! sensor writes ring after ring (that shot is the point before) or column after column (it is
//! the beam count before), and it has nearly the same range and elevation, the azimuth one step
//! further.

use crate::entropy::{Decoder, Encoder, IntModel, UIntModel};

/// Angles are predicted in units of 2^-24 rad (0.06 mm of arc at 1 km).
pub const FINE_BITS: u32 = 24;
/// Largest range, in steps: 2^24 - 1, so that the finest angle (2^-24 rad) still keeps a point
/// within half a step of arc (see [`angle_bits`]). Farther points would be coarser than that, so
/// such a cloud (points farther apart than that) is not coded in scan order.
pub const MAX_RANGE: i64 = (1 << FINE_BITS) - 1;
/// Largest magnitude of an angle in units of 2^-24 rad: 2^26 > π · 2^24.
const MAX_FINE_ANGLE: i64 = 1 << 26;
/// Contexts by the previous residual's bit length, 0..=12.
const CLASSES: usize = 13;
/// Intensity contexts: the previous intensity residual's class times three range-residual
/// classes (the same surface, near, a jump).
const INTENSITY_MODELS: usize = CLASSES * 3;

/// A point quantised in spherical coordinates (spec §8.10).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Spherical {
    /// Distance from the origin, in steps.
    pub range: i64,
    /// Elevation above the xy plane, in units of 2^-k rad, k = [`angle_bits`]`(range)`.
    pub elevation: i64,
    /// Azimuth from +x towards +y, in units of 2^-k rad.
    pub azimuth: i64,
}

/// `k`, the angles' resolution of a point at `range` steps: the smallest k with 2^k > range (the
/// bit length of `range`, at most 24). An input point at range r ≤ range + 1/2 steps is then
/// within half a unit of angle, r / (2 (range + 1)) < 1/2 step of arc, of its decoded direction,
/// and within √(1/4 + 1/2) ≈ 0.87 step of its decoded position (spec §10.4).
pub fn angle_bits(range: i64) -> u32 {
    (64 - (range.max(0) as u64).leading_zeros()).min(FINE_BITS)
}

/// Quantises `p` (metres about the chunk's centre) at `step`; `None` when its range exceeds
/// [`MAX_RANGE`] steps.
pub fn quantise(p: [f64; 3], step: f64) -> Option<Spherical> {
    let rho = p[0].hypot(p[1]);
    let r = (rho.hypot(p[2]) / step).round();
    if r.is_nan() || r > MAX_RANGE as f64 {
        return None;
    }
    let range = r as i64;
    let unit = (1u64 << angle_bits(range)) as f64;
    let elevation = (p[2].atan2(rho) * unit).round() as i64;
    let azimuth = (p[1].atan2(p[0]) * unit).round() as i64;
    Some(Spherical { range, elevation, azimuth })
}

/// Spec §10.4: the position in metres of a point of a chunk whose centre is `centre`.
pub fn position(centre: [f64; 3], s: Spherical, step: f64) -> [f64; 3] {
    let unit = (1u64 << angle_bits(s.range)) as f64;
    let r = s.range as f64 * step;
    let (st, ct) = (s.elevation as f64 / unit).sin_cos();
    let (sf, cf) = (s.azimuth as f64 / unit).sin_cos();
    [centre[0] + r * ct * cf, centre[1] + r * ct * sf, centre[2] + r * st]
}

/// `fine` (units of 2^-24 rad) rounded half up to units of 2^-k rad.
fn to_grid(fine: i64, k: u32) -> i64 {
    let shift = FINE_BITS - k;
    if shift == 0 {
        return fine;
    }
    (fine + (1 << (shift - 1))) >> shift
}

fn class(v: i64) -> usize {
    ((64 - v.unsigned_abs().leading_zeros()) as usize).min(CLASSES - 1)
}

fn range_class(dr: i64) -> usize {
    match dr.unsigned_abs() {
        0..=1 => 0,
        2..=15 => 1,
        _ => 2,
    }
}

/// Largest lag (spec §8.10): how many points back the same beam's previous shot may be.
pub const MAX_LAG: usize = 1 << 16;
/// The lags the reference encoder tries: 1 for a sensor that writes ring after ring (KITTI's
/// files, the Ouster samples), the beam count for one that writes column after column (a
/// Velodyne's firing order, Ouster's native order, Hesai's 40 beams).
const LAG_CANDIDATES: [usize; 9] = [1, 2, 4, 8, 16, 32, 40, 64, 128];
/// Points of a chunk the reference encoder estimates each lag's cost on.
const LAG_SAMPLE: usize = 8192;

fn fine(s: &Spherical) -> (i64, i64) {
    let shift = FINE_BITS - angle_bits(s.range);
    (s.elevation << shift, s.azimuth << shift)
}

/// The azimuth step the chunk predicts with: the median difference, in units of 2^-24 rad, between
/// a point's azimuth and that of the point `lag` before it, over those under 2^20 apart (the
/// reference encoder's choice; any value of magnitude at most 2^26 is valid).
pub fn azimuth_step(points: &[Spherical], lag: usize) -> i64 {
    let mut d: Vec<i64> = (lag..points.len())
        .map(|j| fine(&points[j]).1 - fine(&points[j - lag]).1)
        .filter(|d| d.abs() < 1 << 20)
        .collect();
    if d.is_empty() {
        return 0;
    }
    let mid = d.len() / 2;
    *d.select_nth_unstable(mid).1
}

/// Spec §8.10: what point `j` is predicted from: range, and elevation and azimuth in units of
/// 2^-24 rad: the point `lag` before it with the azimuth `step` added, else the point before it,
/// else zero.
fn predict(points: &[Spherical], j: usize, lag: usize, step: i64) -> (i64, i64, i64) {
    if j >= lag {
        let p = &points[j - lag];
        let (e, a) = fine(p);
        (p.range, e, a + step)
    } else if j > 0 {
        let p = &points[j - 1];
        let (e, a) = fine(p);
        (p.range, e, a)
    } else {
        (0, 0, 0)
    }
}

/// The residuals of point `j` against its prediction.
fn residuals(points: &[Spherical], j: usize, lag: usize, step: i64) -> [i64; 3] {
    let (r, e, a) = predict(points, j, lag, step);
    let s = points[j];
    let k = angle_bits(s.range);
    [s.range - r, s.elevation - to_grid(e, k), s.azimuth - to_grid(a, k)]
}

/// The reference encoder's lag: of [`LAG_CANDIDATES`], the one whose residuals over the chunk's
/// first [`LAG_SAMPLE`] points have the fewest significant bits, if that is under 0.9 times what
/// lag 1 has (the count only estimates the coded size, and lag 1 is right for ring-major sweeps).
pub fn choose_lag(points: &[Spherical]) -> usize {
    let sample = &points[..points.len().min(LAG_SAMPLE)];
    let cost = |lag: usize| -> u64 {
        let step = azimuth_step(sample, lag);
        let bits = |d: &[i64; 3]| d.iter().map(|&v| 1 + u64::from(64 - v.unsigned_abs().leading_zeros())).sum::<u64>();
        (0..sample.len()).map(|j| bits(&residuals(sample, j, lag, step))).sum()
    };
    let one = cost(1);
    let best = LAG_CANDIDATES.into_iter().filter(|&l| l > 1 && l < sample.len()).map(|l| (cost(l), l)).min();
    match best {
        Some((c, l)) if (c as f64) < 0.9 * one as f64 => l,
        _ => 1,
    }
}

/// The models of one scan chunk (spec §8.10).
struct Models {
    lag: UIntModel,
    azimuth_step: IntModel,
    range: Vec<IntModel>,
    elevation: Vec<IntModel>,
    azimuth: Vec<IntModel>,
    intensity: Vec<IntModel>,
}

impl Models {
    fn new() -> Models {
        Models {
            lag: UIntModel::default(),
            azimuth_step: IntModel::default(),
            range: vec![IntModel::default(); CLASSES],
            elevation: vec![IntModel::default(); CLASSES],
            azimuth: vec![IntModel::default(); CLASSES],
            intensity: vec![IntModel::default(); INTENSITY_MODELS],
        }
    }
}

/// The coding state the point before carries: its intensity and the classes of its residuals
/// (range, elevation, azimuth, intensity).
#[derive(Default)]
struct Previous {
    intensity: i64,
    classes: [usize; 4],
}

impl Previous {
    fn update(&mut self, residuals: [i64; 3]) {
        for (c, &r) in self.classes.iter_mut().zip(&residuals) {
            *c = class(r);
        }
    }
}

/// Codes a chunk: its centre, then its points (about that centre) in order, each with its
/// quantised intensity when given.
pub fn encode_chunk(centre: [f64; 3], points: &[Spherical], intensity: Option<&[u16]>) -> Vec<u8> {
    encode_chunk_with_lag(centre, points, intensity, choose_lag(points))
}

fn encode_chunk_with_lag(centre: [f64; 3], points: &[Spherical], intensity: Option<&[u16]>, lag: usize) -> Vec<u8> {
    let mut enc = Encoder::new();
    let mut m = Models::new();
    for c in centre {
        enc.raw_bits(c.to_bits(), 64);
    }
    let step = azimuth_step(points, lag);
    m.lag.encode(&mut enc, lag as u64 - 1);
    m.azimuth_step.encode(&mut enc, step);
    let mut prev = Previous::default();
    for j in 0..points.len() {
        let d = residuals(points, j, lag, step);
        m.range[prev.classes[0]].encode(&mut enc, d[0]);
        m.elevation[prev.classes[1]].encode(&mut enc, d[1]);
        m.azimuth[prev.classes[2]].encode(&mut enc, d[2]);
        if let Some(values) = intensity {
            let v = values[j] as i64;
            let di = v - prev.intensity;
            m.intensity[prev.classes[3] * 3 + range_class(d[0])].encode(&mut enc, di);
            prev.intensity = v;
            prev.classes[3] = class(di);
        }
        prev.update(d);
    }
    enc.finish()
}

/// A decoded chunk: its centre, its points about it, their quantised intensities.
pub type DecodedChunk = ([f64; 3], Vec<Spherical>, Option<Vec<u16>>);

/// Decodes a chunk of `n` points; the error says what was wrong and at which point.
pub fn decode_chunk(payload: &[u8], n: usize, intensity: bool) -> Result<DecodedChunk, String> {
    let mut dec = Decoder::new(payload);
    let mut m = Models::new();
    let centre: [f64; 3] = std::array::from_fn(|_| f64::from_bits(dec.raw_bits(64)));
    if !centre.iter().all(|c| c.is_finite()) {
        return Err(format!("centre {centre:?} is not finite"));
    }
    let lag = m.lag.decode(&mut dec).saturating_add(1);
    if lag > MAX_LAG as u64 {
        return Err(format!("lag {lag} is over {MAX_LAG}"));
    }
    let lag = lag as usize;
    let step = m.azimuth_step.decode(&mut dec);
    if step.unsigned_abs() > MAX_FINE_ANGLE as u64 {
        return Err(format!("azimuth step {step} is outside ±2^26"));
    }
    let mut points = Vec::with_capacity(n);
    let mut values = intensity.then(|| Vec::with_capacity(n));
    let mut prev = Previous::default();
    for j in 0..n {
        let d = [
            m.range[prev.classes[0]].decode(&mut dec),
            m.elevation[prev.classes[1]].decode(&mut dec),
            m.azimuth[prev.classes[2]].decode(&mut dec),
        ];
        let (pr, pe, pa) = predict(&points, j, lag, step);
        let range = pr.checked_add(d[0]).filter(|r| (0..=MAX_RANGE).contains(r));
        let Some(range) = range else {
            return Err(format!("point {j}: range {pr} + {} is outside 0..=2^24-1", d[0]));
        };
        let k = angle_bits(range);
        // |pred| ≤ 2^26 + 2^26 and |the residual| < 2^63 keep this exact; larger is an error.
        let angle = |pred_fine: i64, residual: i64, what: &str| -> Result<i64, String> {
            let v = to_grid(pred_fine, k).checked_add(residual);
            match v.filter(|v| v.unsigned_abs() <= (MAX_FINE_ANGLE >> (FINE_BITS - k)) as u64) {
                Some(v) => Ok(v),
                None => Err(format!("point {j}: {what} outside ±2^26 units of 2^-24 rad")),
            }
        };
        let elevation = angle(pe, d[1], "elevation")?;
        let azimuth = angle(pa, d[2], "azimuth")?;
        if let Some(values) = values.as_mut() {
            let di = m.intensity[prev.classes[3] * 3 + range_class(d[0])].decode(&mut dec);
            let v = prev.intensity.checked_add(di).filter(|v| (0..=u16::MAX as i64).contains(v));
            let Some(v) = v else {
                return Err(format!("point {j}: intensity {} + {di} is outside 0..=65535", prev.intensity));
            };
            values.push(v as u16);
            prev.intensity = v;
            prev.classes[3] = class(di);
        }
        if dec.overrun() {
            return Err(format!("the payload ends within point {j}"));
        }
        points.push(Spherical { range, elevation, azimuth });
        prev.update(d);
    }
    Ok((centre, points, values))
}

/// The reference encoder's search for a sweep's centre (spec §8.10, informative): where its
/// sensor was, found as the point about which a sample of the sweep (4 runs of 512 consecutive
/// points) has the fewest significant residual bits in scan order. It starts from the best of the
/// coordinates' origin (a sweep in its sensor's frame), the middle of the bounding box and the
/// centroid of the densest 1 % of 0.25 m cells (a sweep is densest around its sensor), and
/// [`CentreSearch::refine`] then moves along each axis in steps halving from 2 m (8 m from the
/// last two) to 1/64 m. Centres are rounded to a multiple of `step`.
pub struct CentreSearch {
    sample: Vec<[f64; 3]>,
    step: f64,
    start: [f64; 3],
    start_cost: u64,
    delta: f64,
}

impl CentreSearch {
    pub fn new(positions: &[[f64; 3]], bounds: ([f64; 3], [f64; 3]), step: f64) -> CentreSearch {
        const RUN: usize = 512;
        let sample: Vec<[f64; 3]> = if positions.len() <= 4 * RUN {
            positions.to_vec()
        } else {
            (0..4)
                .flat_map(|i| {
                    let s = i * (positions.len() - RUN) / 3;
                    positions[s..s + RUN].to_vec()
                })
                .collect()
        };
        let (lo, hi) = bounds;
        let middle: [f64; 3] = std::array::from_fn(|a| (lo[a] + hi[a]) / 2.0);
        let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - lo[a]) / 0.25).floor() as i64) };
        let mut counts: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
        positions.iter().for_each(|p| *counts.entry(cell(p)).or_insert(0) += 1);
        let mut sizes: Vec<u32> = counts.values().copied().collect();
        let threshold = match sizes.len() {
            0 => 0,
            len => *sizes.select_nth_unstable(len - 1 - (len - 1) / 100).1,
        };
        let (mut sum, mut n) = ([0.0; 3], 0.0);
        for p in positions.iter().filter(|p| counts.get(&cell(p)).is_some_and(|&k| k >= threshold)) {
            (0..3).for_each(|a| sum[a] += p[a]);
            n += 1.0;
        }
        let dense = if n > 0.0 { sum.map(|v| v / n) } else { middle };
        let mut search = CentreSearch { sample, step, start: [0.0; 3], start_cost: u64::MAX, delta: 2.0 };
        for (c, delta) in [([0.0; 3], 2.0), (middle, 8.0), (dense, 8.0)] {
            let k = search.cost(c);
            if k < search.start_cost {
                (search.start, search.start_cost, search.delta) = (c, k, delta);
            }
        }
        search
    }

    fn cost(&self, c: [f64; 3]) -> u64 {
        let q: Option<Vec<Spherical>> =
            self.sample.iter().map(|p| quantise([p[0] - c[0], p[1] - c[1], p[2] - c[2]], self.step)).collect();
        let Some(q) = q else { return u64::MAX };
        let s = azimuth_step(&q, 1);
        let bits = |d: &[i64; 3]| d.iter().map(|&v| 1 + u64::from(64 - v.unsigned_abs().leading_zeros())).sum::<u64>();
        (0..q.len()).map(|j| bits(&residuals(&q, j, 1, s))).sum()
    }

    fn rounded(&self, c: [f64; 3]) -> [f64; 3] {
        c.map(|v| (v / self.step).round() * self.step)
    }

    /// The best start, before any search.
    pub fn rough(&self) -> [f64; 3] {
        self.rounded(self.start)
    }

    /// The centre the search ends at.
    pub fn refine(&self) -> [f64; 3] {
        let (mut c, mut best, mut delta) = (self.start, self.start_cost, self.delta);
        while delta >= 1.0 / 64.0 {
            for a in 0..3 {
                for sign in [1.0, -1.0] {
                    loop {
                        let mut t = c;
                        t[a] += sign * delta;
                        let k = self.cost(t);
                        if k >= best {
                            break;
                        }
                        (c, best) = (t, k);
                    }
                }
            }
            delta /= 2.0;
        }
        self.rounded(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_bits_keeps_one_unit_of_angle_under_one_step_of_arc() {
        for range in 0..5000i64 {
            let k = angle_bits(range);
            assert!(range < 1 << k, "range {range}");
            assert!(k == 0 || range + 1 > 1 << (k - 1), "k is the smallest: {range}");
        }
        assert_eq!(angle_bits(MAX_RANGE), FINE_BITS);
    }

    #[test]
    fn quantised_points_lie_within_half_a_step_of_range_and_of_arc() {
        let step = 0.01;
        let mut seed = 7u64;
        for i in 0..40000 {
            // Half of them within 10 steps of the origin, where the angles are coarsest.
            let scale = if i % 2 == 0 { 160.0 } else { 20.0 * step };
            let mut c = || {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale
            };
            let p = [c(), c(), c() / 8.0];
            let q = position([0.0; 3], quantise(p, step).unwrap(), step);
            let err = (0..3).map(|a| (q[a] - p[a]).powi(2)).sum::<f64>().sqrt();
            assert!(err <= step * 3f64.sqrt() / 2.0 + 1e-9, "{p:?} -> {q:?}: {err}");
        }
    }

    /// A 16-beam sensor in a 10 x 14 m room, 600 shots a turn: ring after ring, or column after
    /// column (all beams of one azimuth, then the next, as Velodyne fires them).
    fn room(column_major: bool) -> Vec<Spherical> {
        let shot = |beam: usize, col: usize| {
            let (e, a) = ((-15.0 + 2.0 * beam as f64).to_radians(), col as f64 * std::f64::consts::TAU / 600.0);
            let dir = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
            // Distance to the walls at x = ±5, y = ±7, floor z = -1.8, ceiling z = 1.2.
            let t = [5.0, 7.0, if dir[2] < 0.0 { 1.8 } else { 1.2 }]
                .iter()
                .zip(&dir)
                .map(|(h, d)| if d.abs() > 1e-9 { h / d.abs() } else { f64::INFINITY })
                .fold(f64::INFINITY, f64::min);
            quantise(dir.map(|d| d * t), 0.01).unwrap()
        };
        let mut v = Vec::new();
        for outer in 0..if column_major { 600 } else { 16 } {
            for inner in 0..if column_major { 16 } else { 600 } {
                v.push(if column_major { shot(inner, outer) } else { shot(outer, inner) });
            }
        }
        v
    }

    #[test]
    fn the_lag_follows_the_sensors_order() {
        // Measured: 3 935 bytes ring after ring; column after column 3 137 with lag 16 and
        // 11 473 with lag 1.
        let (rings, columns) = (room(false), room(true));
        assert_eq!(choose_lag(&rings), 1);
        assert_eq!(choose_lag(&columns), 16);
        let ring_bytes = encode_chunk([0.0; 3], &rings, None).len();
        let column_bytes = encode_chunk([0.0; 3], &columns, None).len();
        let column_lag_1 = encode_chunk_with_lag([0.0; 3], &columns, None, 1).len();
        assert!((column_bytes as f64) < 1.15 * ring_bytes as f64, "{column_bytes} vs {ring_bytes}");
        assert!(column_lag_1 as f64 > 1.3 * column_bytes as f64, "{column_lag_1} vs {column_bytes}");
        let (_, back, _) = decode_chunk(&encode_chunk([0.0; 3], &columns, None), columns.len(), false).unwrap();
        assert_eq!(back, columns);
    }

    #[test]
    fn chunks_round_trip_and_reject_truncation() {
        let step = 0.02;
        let points: Vec<Spherical> = (0..3000)
            .map(|i| {
                let a = i as f64 * 0.003;
                let r = 10.0 + (i % 97) as f64 * 0.05;
                quantise([r * a.cos(), r * a.sin(), -1.7 + (i / 1000) as f64 * 0.3], step).unwrap()
            })
            .collect();
        let intensity: Vec<u16> = (0..3000).map(|i| (i * 37 % 256) as u16).collect();
        let bytes = encode_chunk([0.0; 3], &points, Some(&intensity));
        let (_, back, values) = decode_chunk(&bytes, points.len(), true).unwrap();
        assert_eq!(back, points);
        assert_eq!(values.unwrap(), intensity);
        let (_, back, values) = decode_chunk(&encode_chunk([0.0; 3], &points, None), points.len(), false).unwrap();
        assert_eq!((back, values), (points.clone(), None));
        let err = decode_chunk(&bytes[..bytes.len() / 2], points.len(), true).unwrap_err();
        assert!(err.contains("the payload ends within point"), "{err}");
    }
}
