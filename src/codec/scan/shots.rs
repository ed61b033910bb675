//! The shot layout of a scan chunk (spec §8.10.2, 1.12): the lag layout's predictor (the point
//! `L` before), with each point's azimuth a whole number of shot steps past that point's plus a
//! residual, and richer contexts. A spinning LiDAR fires at fixed azimuth steps, and a file that
//! leaves out some returns (KITTI's HDL-64E rings skip one shot in about seven, and miss others
//! where nothing echoes) moves by one, two or more shots from point to point: a fixed azimuth step
//! pays a large residual each time, a count of shots a fraction of a bit. The range is coded
//! first, in contexts of the last three range residuals (a noisy surface, a smooth one, an edge);
//! the shot count in contexts of how long its value has repeated (the skipped shots recur at a
//! steady rhythm); the elevation from the point `L` before, or from a running mean along the ring
//! (which averages out the input's rounding) where the encoder finds that smaller.

use super::lag::{choose_lag, MAX_LAG};
use super::{
    angle_bits, class, fine, point_from, to_grid, Coded, Intensities, Source, Spherical, CLASSES, FINE_BITS,
    MAX_FINE_ANGLE,
};
use crate::entropy::{Coder, IntModel, UIntModel};

/// Largest |n · s| (fine units) of a point's whole shot steps: two turns at most.
const MAX_STEPS_ANGLE: i64 = 1 << 27;
/// Shot steps at or past this angle (fine units, about a radian) start a new ring: the running
/// elevation restarts.
const NEW_RING_ANGLE: i64 = 1 << 24;
/// Shot-step contexts: how many points the previous point's count had repeated for (0..=15) times
/// that count (0, 1, 2, other).
const REPEATS: usize = 16;
const STEP_CONTEXTS: usize = REPEATS * 4;
/// Azimuth contexts: the previous azimuth residual's class times whether this point's count is
/// other than one or two shots (returns dropped: a new surface, likely a different jitter).
const AZIMUTH_CONTEXTS: usize = CLASSES * 2;
/// Fraction bits of the running elevation, and how far it moves towards each point's (1 / 2^g).
const RUNNING_FRACTION: u32 = 8;
const RUNNING_GAIN: u32 = 2;
/// A range residual of this class or more (64 steps) is a new surface: the running elevation
/// restarts there.
const NEW_SURFACE_CLASS: usize = 7;
/// Candidate shot steps: the median azimuth difference between a point and the point `L` before
/// it, divided by each of these (KITTI's rings move two shots a point, and one in about seven).
const STEP_DIVISORS: [i64; 2] = [1, 2];
/// Points of a chunk the reference encoder estimates each candidate step on.
const STEP_SAMPLE: usize = 8192;

/// Where a point's elevation is predicted from (spec §8.10.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ElevationSource {
    /// The point `L` before.
    Previous = 0,
    /// The running mean of the points before it on the same ring and surface.
    Running = 1,
}

/// The encoder's parameters of a shot-layout chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShotParams {
    pub lag: usize,
    /// The azimuth between shots, in units of 2^-24 rad.
    pub step: i64,
}

impl ShotParams {
    /// The reference encoder's parameters for `points`: the lag layout's lag, and as the step, of
    /// the median azimuth difference at that lag divided by 1 or 2 (then refined, [`refine`]),
    /// the one whose shot counts and azimuth residuals over the first [`STEP_SAMPLE`] points have
    /// the fewest significant bits. `input`: the lag and the input's azimuth differences at it
    /// ([`input_steps`]); `None`: the points' own.
    pub fn choose(points: &[Spherical], input: Option<(usize, &[f64])>) -> ShotParams {
        let sample = &points[..points.len().min(STEP_SAMPLE)];
        let own: Vec<f64>;
        let (lag, differences) = match input {
            Some(v) => v,
            None => {
                let lag = choose_lag(points);
                own = (lag..sample.len()).map(|j| (fine(&sample[j]).1 - fine(&sample[j - lag]).1) as f64).collect();
                (lag, &own[..])
            }
        };
        let mut small: Vec<f64> = differences.iter().copied().filter(|d| d.abs() < MAX_STEP && *d != 0.0).collect();
        if small.is_empty() {
            return ShotParams { lag, step: 0 };
        }
        let mid = small.len() / 2;
        let median = *small.select_nth_unstable_by(mid, f64::total_cmp).1;
        let bits = |v: i64| u64::from(64 - v.unsigned_abs().leading_zeros());
        let cost = |step: i64| -> u64 {
            let mut previous = 0;
            (lag..sample.len())
                .map(|j| {
                    let (from, p) = (fine(&sample[j - lag]).1, &sample[j]);
                    let n = nearest_steps(from, fine(p).1, step);
                    let residual = p.azimuth - to_grid(from + n * step, angle_bits(p.range));
                    let changed = bits(n - previous);
                    previous = n;
                    changed + bits(residual)
                })
                .sum()
        };
        let candidates = STEP_DIVISORS.map(|d| refine(&small, median / d as f64));
        let step = candidates.into_iter().min_by_key(|&s| (cost(s), -s.abs())).unwrap_or(0);
        ShotParams { lag, step }
    }
}

/// Largest azimuth difference (fine units, about 0.02 rad) the step is measured on.
const MAX_STEP: f64 = 335_544.0;

/// The step, in whole fine units, that best fits `differences` (fine units) as whole numbers of
/// steps near `guess`: the median of each difference over its number of steps (the median of the
/// differences themselves is biased where some points skip a shot and others do not).
fn refine(differences: &[f64], guess: f64) -> i64 {
    let mut per_shot: Vec<f64> = differences
        .iter()
        .filter_map(|&d| {
            let n = (d / guess).round();
            (n != 0.0).then_some(d / n)
        })
        .collect();
    if per_shot.is_empty() {
        return guess.round() as i64;
    }
    let mid = per_shot.len() / 2;
    per_shot.select_nth_unstable_by(mid, f64::total_cmp).1.round() as i64
}

/// The reference encoder's azimuth differences of a chunk's input points `positions` (metres)
/// about `centre`, in units of 2^-24 rad: each point's azimuth less that of the point `lag`
/// before it, over the first [`STEP_SAMPLE`] points; measured on the input rather than on the
/// quantised points, whose coarse angles (near points, coarse steps) round them to their grid.
pub fn input_steps(positions: &[[f64; 3]], centre: [f64; 3], lag: usize) -> Vec<f64> {
    let unit = (1u64 << FINE_BITS) as f64;
    let sample = &positions[..positions.len().min(STEP_SAMPLE)];
    let azimuths: Vec<f64> = sample.iter().map(|p| (p[1] - centre[1]).atan2(p[0] - centre[0]) * unit).collect();
    (lag..azimuths.len()).map(|j| azimuths[j] - azimuths[j - lag]).collect()
}

/// The whole shot steps from `from` (fine units) nearest to `to`, within [`MAX_STEPS_ANGLE`].
fn nearest_steps(from: i64, to: i64, step: i64) -> i64 {
    if step == 0 {
        return 0;
    }
    let n = ((to - from) as f64 / step as f64).round() as i64;
    n.clamp(-MAX_STEPS_ANGLE / step.abs(), MAX_STEPS_ANGLE / step.abs())
}

/// The models of a shot-layout chunk.
struct Models {
    range: Vec<IntModel>,
    steps: Vec<IntModel>,
    elevation: Vec<IntModel>,
    azimuth: Vec<IntModel>,
}

/// What the walk carries from point to point (spec §8.10.2).
#[derive(Default)]
struct State {
    /// The last three range residuals' magnitudes, the latest first.
    ranges: [u64; 3],
    /// The previous point's shot count, and for how many points before it that count had repeated.
    steps: i64,
    repeats: usize,
    /// The classes of the previous point's elevation and azimuth residuals.
    elevation_class: usize,
    azimuth_class: usize,
    /// The running elevation in fine units times 2^[`RUNNING_FRACTION`]; `None` at a restart.
    running: Option<i64>,
}

impl State {
    fn range_context(&self) -> usize {
        let [a, b, c] = self.ranges;
        class(((2 * a + b + c) >> 2).min(i64::MAX as u64) as i64)
    }

    fn step_context(&self) -> usize {
        let count = if (0..=2).contains(&self.steps) { self.steps as usize } else { 3 };
        self.repeats.min(REPEATS - 1) * 4 + count
    }

    fn update(&mut self, n: i64, d: [i64; 3], fine_elevation: i64, restart: bool) {
        self.ranges = [d[0].unsigned_abs(), self.ranges[0], self.ranges[1]];
        self.repeats = if n == self.steps { self.repeats + 1 } else { 0 };
        self.steps = n;
        (self.elevation_class, self.azimuth_class) = (class(d[1]), class(d[2]));
        let at = fine_elevation << RUNNING_FRACTION;
        self.running = Some(match self.running {
            Some(r) if !restart => r + ((at - r) >> RUNNING_GAIN),
            _ => at,
        });
    }
}

/// Whether a point restarts the running elevation: the chunk's first, a new ring, a new surface.
fn restarts(j: usize, n: i64, step: i64, dr: i64) -> bool {
    j == 0 || n.saturating_mul(step).unsigned_abs() >= NEW_RING_ANGLE as u64 || class(dr) >= NEW_SURFACE_CLASS
}

/// What point `j` is predicted from before its shot steps: range, and elevation and azimuth in
/// units of 2^-24 rad, of the point `lag` before it, else the point before it, else zero.
fn base(points: &[Spherical], j: usize, lag: usize) -> (i64, i64, i64) {
    let i = if j >= lag { j - lag } else { j.wrapping_sub(1) };
    points.get(i).map_or((0, 0, 0), |p| {
        let (e, a) = fine(p);
        (p.range, e, a)
    })
}

/// The reference encoder's elevation source: the one whose elevation residuals (with each point's
/// nearest shot count) have the fewer significant bits (a tie: the point before).
fn choose_elevation_source(points: &[Spherical], params: ShotParams) -> ElevationSource {
    let bits = |v: i64| u64::from(64 - v.unsigned_abs().leading_zeros());
    let (mut previous, mut running) = (0u64, 0u64);
    let mut state: Option<i64> = None;
    for (j, p) in points.iter().enumerate() {
        let (pr, pe, pa) = base(points, j, params.lag);
        let (e, a) = fine(p);
        let restart = restarts(j, nearest_steps(pa, a, params.step), params.step, p.range - pr);
        let k = angle_bits(p.range);
        let from_running = match state {
            Some(r) if !restart => r >> RUNNING_FRACTION,
            _ => pe,
        };
        previous += bits(p.elevation - to_grid(pe, k));
        running += bits(p.elevation - to_grid(from_running, k));
        let at = e << RUNNING_FRACTION;
        state = Some(match state {
            Some(r) if !restart => r + ((at - r) >> RUNNING_GAIN),
            _ => at,
        });
    }
    if running < previous {
        ElevationSource::Running
    } else {
        ElevationSource::Previous
    }
}

/// The reference encoder's shot count for point `p` predicted from azimuth `from` (fine units):
/// the nearest whole number of steps, or where the azimuth's unit is coarser than a third of a
/// step (near points, where several counts give nearly the same azimuth) the previous point's
/// count when that leaves a residual of at most one unit (it keeps the counts' rhythm, which
/// their contexts predict).
fn choose_steps(s: &State, p: &Spherical, from: i64, step: i64) -> i64 {
    let k = angle_bits(p.range);
    let nearest = nearest_steps(from, fine(p).1, step);
    if 3 << (FINE_BITS - k) <= step.abs() || s.steps.abs() > MAX_STEPS_ANGLE / step.abs().max(1) {
        return nearest;
    }
    match (p.azimuth - to_grid(from + s.steps * step, k)).abs() <= 1 {
        true => s.steps,
        false => nearest,
    }
}

/// Codes the points of a chunk after its centre and layout: its lag, shot step and elevation
/// source, then each point with its quantised intensity when the source has them (and, `cells`,
/// its cell: spec §10.4). `params` is the encoder's (the decoder reads them). Returns the points
/// and intensities coded; the error says what was wrong and at which point.
pub(crate) fn code_points<C: Coder>(c: &mut C, src: Source, params: ShotParams, cells: bool) -> Result<Coded, String> {
    let lag = c.uint(&mut UIntModel::default(), params.lag as u64 - 1).saturating_add(1);
    if lag > MAX_LAG as u64 {
        return Err(format!("lag {lag} is over {MAX_LAG}"));
    }
    let lag = lag as usize;
    let step = c.int(&mut IntModel::default(), params.step);
    if step.unsigned_abs() > MAX_FINE_ANGLE as u64 {
        return Err(format!("shot step {step} is outside ±2^26"));
    }
    let source = src.points().map_or(ElevationSource::Previous, |p| choose_elevation_source(p, params));
    let source = match c.uint(&mut UIntModel::default(), source as u64) {
        0 => ElevationSource::Previous,
        1 => ElevationSource::Running,
        other => return Err(format!("unknown elevation source {other}")),
    };
    if c.overrun() {
        return Err("the payload ends within the shot layout's parameters".into());
    }
    let mut m = Models {
        range: vec![IntModel::default(); CLASSES],
        steps: vec![IntModel::default(); STEP_CONTEXTS],
        elevation: vec![IntModel::default(); CLASSES],
        azimuth: vec![IntModel::default(); AZIMUTH_CONTEXTS],
    };
    let mut out = Coded::with_capacity(&src, cells);
    out.rings = super::ring_filter::Rings::Lag(lag);
    let mut intensities = Intensities::new(1);
    let mut s = State::default();
    for j in 0..src.len() {
        let p = src.point(j);
        let (pr, pe, pa) = base(&out.points, j, lag);
        let dr = c.int(&mut m.range[s.range_context()], p.range - pr);
        let Some(range) = pr.checked_add(dr).filter(|r| (0..=super::MAX_RANGE).contains(r)) else {
            return Err(format!("point {j}: range {pr} + {dr} is outside 0..=2^24-1"));
        };
        let chosen = match src {
            Source::Points(..) => choose_steps(&s, &p, pa, step),
            Source::Count(..) => 0,
        };
        let n = c.int(&mut m.steps[s.step_context()], chosen);
        let Some(turn) = n.checked_mul(step).filter(|v| v.unsigned_abs() <= MAX_STEPS_ANGLE as u64) else {
            return Err(format!("point {j}: {n} shot steps of {step} is over 2^27 units of 2^-24 rad"));
        };
        let restart = restarts(j, n, step, dr);
        let pe = match (source, s.running) {
            (ElevationSource::Running, Some(r)) if !restart => r >> RUNNING_FRACTION,
            _ => pe,
        };
        let k = angle_bits(range);
        let g = usize::from(!(1..=2).contains(&n));
        let de = c.int(&mut m.elevation[s.elevation_class], p.elevation - to_grid(pe, k));
        let da = c.int(&mut m.azimuth[s.azimuth_class * 2 + g], p.azimuth - to_grid(pa + turn, k));
        let point = point_from((pr, pe, pa + turn), [dr, de, da]).map_err(|e| format!("point {j}: {e}"))?;
        out.push(c, &src, j, point, |c| intensities.code(c, 0, src.intensity(j), dr))?;
        s.update(n, [dr, de, da], fine(&point).0, restart);
    }
    Ok(out)
}
