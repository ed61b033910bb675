//! The lag layout of a scan chunk (spec §8.10, the only one of 1.7): each point predicted from the
//! point `L` before it in the file, the same beam's previous shot when the file is written ring
//! after ring (`L` = 1) or column after column with every return present (`L` = the beam count).

use super::{
    angle_bits, class, fine, point_from, to_grid, Coded, Intensities, Source, Spherical, CLASSES, MAX_FINE_ANGLE,
};
use crate::entropy::{Coder, IntModel, UIntModel};

/// Largest lag (spec §8.10): how many points back the same beam's previous shot may be.
pub const MAX_LAG: usize = 1 << 16;
/// The lags the reference encoder tries: 1 for a sensor that writes ring after ring (KITTI's
/// files, the Ouster samples), the beam count for one that writes column after column (a
/// Velodyne's firing order, Ouster's native order, Hesai's 40 beams).
const LAG_CANDIDATES: [usize; 9] = [1, 2, 4, 8, 16, 32, 40, 64, 128];
/// Points of a chunk the reference encoder estimates each lag's cost on.
const LAG_SAMPLE: usize = 8192;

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

/// The residuals of point `j` against its prediction (the reference encoder's estimates).
pub fn residuals(points: &[Spherical], j: usize, lag: usize, step: i64) -> [i64; 3] {
    let (r, e, a) = predict(points, j, lag, step);
    let s = points[j];
    let k = angle_bits(s.range);
    [s.range - r, s.elevation - to_grid(e, k), s.azimuth - to_grid(a, k)]
}

/// Significant bits of residuals, the reference encoder's estimate of their cost.
pub fn residual_bits(d: &[i64; 3]) -> u64 {
    d.iter().map(|&v| 1 + u64::from(64 - v.unsigned_abs().leading_zeros())).sum()
}

/// The reference encoder's lag: of [`LAG_CANDIDATES`], the one whose residuals over the chunk's
/// first [`LAG_SAMPLE`] points have the fewest significant bits, if that is under 0.9 times what
/// lag 1 has (the count only estimates the coded size, and lag 1 is right for ring-major sweeps).
pub fn choose_lag(points: &[Spherical]) -> usize {
    let sample = &points[..points.len().min(LAG_SAMPLE)];
    let cost = |lag: usize| -> u64 {
        let step = azimuth_step(sample, lag);
        (0..sample.len()).map(|j| residual_bits(&residuals(sample, j, lag, step))).sum()
    };
    let one = cost(1);
    let best = LAG_CANDIDATES.into_iter().filter(|&l| l > 1 && l < sample.len()).map(|l| (cost(l), l)).min();
    match best {
        Some((c, l)) if (c as f64) < 0.9 * one as f64 => l,
        _ => 1,
    }
}

/// The models of a lag-layout chunk (spec §8.10).
struct Models {
    lag: UIntModel,
    azimuth_step: IntModel,
    range: Vec<IntModel>,
    elevation: Vec<IntModel>,
    azimuth: Vec<IntModel>,
}

impl Models {
    fn new() -> Models {
        Models {
            lag: UIntModel::default(),
            azimuth_step: IntModel::default(),
            range: vec![IntModel::default(); CLASSES],
            elevation: vec![IntModel::default(); CLASSES],
            azimuth: vec![IntModel::default(); CLASSES],
        }
    }
}

/// Codes the points of a chunk after its centre (and layout), each with its quantised intensity
/// when the source has them (and, `cells`, its cell: spec §10.4); `lag` is the encoder's (the decoder reads it). Returns the points
/// and intensities coded; the error says what was wrong and at which point.
pub(crate) fn code_points<C: Coder>(c: &mut C, src: Source, lag: usize, cells: bool) -> Result<Coded, String> {
    let mut m = Models::new();
    let lag = c.uint(&mut m.lag, lag as u64 - 1).saturating_add(1);
    if lag > MAX_LAG as u64 {
        return Err(format!("lag {lag} is over {MAX_LAG}"));
    }
    let lag = lag as usize;
    let step = c.int(&mut m.azimuth_step, src.points().map_or(0, |p| azimuth_step(p, lag)));
    if step.unsigned_abs() > MAX_FINE_ANGLE as u64 {
        return Err(format!("azimuth step {step} is outside ±2^26"));
    }
    let mut out = Coded::with_capacity(&src, cells);
    out.rings = super::ring_filter::Rings::Lag(lag);
    let mut intensities = Intensities::new(1);
    let mut classes = [0; 3];
    for j in 0..src.len() {
        let (pr, pe, pa) = predict(&out.points, j, lag, step);
        let p = src.point(j);
        let k = angle_bits(p.range);
        let d = [
            c.int(&mut m.range[classes[0]], p.range - pr),
            c.int(&mut m.elevation[classes[1]], p.elevation - to_grid(pe, k)),
            c.int(&mut m.azimuth[classes[2]], p.azimuth - to_grid(pa, k)),
        ];
        let point = point_from((pr, pe, pa), d).map_err(|e| format!("point {j}: {e}"))?;
        out.push(c, &src, j, point, |c| intensities.code(c, 0, src.intensity(j), d[0]))?;
        classes = d.map(class);
    }
    Ok(out)
}
