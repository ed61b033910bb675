//! The reference encoder's search for a sweep's centre (spec §8.10, informative).

use super::lag::{azimuth_step, residual_bits, residuals};
use super::{angle_bits, fine, quantise, sensor, to_grid, Spherical};
use crate::codec::fold_hash::FoldHash;
use crate::codec::parallel::parallel_map;

/// How many points back the window cost looks for a point's predictor.
const WINDOW: usize = 64;
/// Points in each of the runs a sweep not written ring after ring is measured on.
const BEAM_RUN: usize = 4096;
/// The window cost is used where it is under this fraction of lag 1's.
const WINDOW_GAIN: f64 = 1.0;

/// The significant bits of each point's residuals against the best of the `window` points before
/// it (no azimuth step): a cost that does not depend on the order the sensor's beams are written in.
fn window_cost(q: &[Spherical], window: usize) -> u64 {
    (1..q.len())
        .map(|j| {
            let p = q[j];
            let k = angle_bits(p.range);
            (j.saturating_sub(window)..j)
                .map(|i| {
                    let (e, a) = fine(&q[i]);
                    residual_bits(&[p.range - q[i].range, p.elevation - to_grid(e, k), p.azimuth - to_grid(a, k)])
                })
                .min()
                .unwrap_or(0)
        })
        .sum()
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
    /// 1: the cost of lag 1; more: each point predicted from the best of that many points before.
    window: usize,
    /// For a sweep not written ring after ring: 4 runs of [`BEAM_RUN`] consecutive points spread
    /// over it (or all of it), and where each run ends.
    runs: (Vec<[f64; 3]>, Vec<usize>),
    start: [f64; 3],
    start_cost: u64,
    delta: f64,
    /// Threads the beam layout's cost codes its runs on (the result is the same).
    threads: usize,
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
        // Each point's cell, numbered in order of first appearance, and each cell's count: the
        // points of the dense cells are then found without hashing their cells again.
        let mut numbers: std::collections::HashMap<[i64; 3], u32, FoldHash> = Default::default();
        let mut counts: Vec<u32> = Vec::new();
        let cell_of: Vec<u32> = positions
            .iter()
            .map(|p| {
                let k = *numbers.entry(cell(p)).or_insert_with(|| {
                    counts.push(0);
                    counts.len() as u32 - 1
                });
                counts[k as usize] += 1;
                k
            })
            .collect();
        let mut sizes = counts.clone();
        let threshold = match sizes.len() {
            0 => 0,
            len => *sizes.select_nth_unstable(len - 1 - (len - 1) / 100).1,
        };
        let (mut sum, mut n) = ([0.0; 3], 0.0);
        for (p, _) in positions.iter().zip(&cell_of).filter(|(_, &k)| counts[k as usize] >= threshold) {
            (0..3).for_each(|a| sum[a] += p[a]);
            n += 1.0;
        }
        let dense = if n > 0.0 { sum.map(|v| v / n) } else { middle };
        let mut search = CentreSearch {
            sample,
            step,
            window: 1,
            runs: (Vec::new(), Vec::new()),
            start: [0.0; 3],
            start_cost: u64::MAX,
            delta: 2.0,
            threads: 1,
        };
        let starts = [([0.0; 3], 2.0), (middle, 8.0), (dense, 8.0)];
        let best = |search: &CentreSearch| starts.iter().map(|&(c, _)| search.cost(c)).collect::<Vec<_>>();
        let by_lag = best(&search);
        search.window = WINDOW;
        let by_window = best(&search);
        // A file whose points do not follow their beam's previous shot (column after column,
        // staggered) searches with the window.
        if (*by_window.iter().min().unwrap_or(&0) as f64) >= WINDOW_GAIN * *by_lag.iter().min().unwrap_or(&0) as f64 {
            search.window = 1;
        }
        let costs = if search.window == 1 {
            by_lag
        } else {
            let n = positions.len();
            search.runs = if n <= 4 * BEAM_RUN {
                (positions.to_vec(), vec![n])
            } else {
                let starts = (0..4).map(|i| i * (n - BEAM_RUN) / 3);
                (
                    starts.flat_map(|s| positions[s..s + BEAM_RUN].to_vec()).collect(),
                    (1..=4).map(|i| i * BEAM_RUN).collect(),
                )
            };
            starts.iter().map(|&(c, _)| search.beam_cost(c)).collect()
        };
        for (&(c, delta), k) in starts.iter().zip(costs) {
            if k < search.start_cost {
                (search.start, search.start_cost, search.delta) = (c, k, delta);
            }
        }
        search
    }

    /// The search with the beam layout's runs coded on up to `threads` threads (0 = all cores);
    /// where it ends does not depend on them.
    pub fn with_threads(self, threads: usize) -> CentreSearch {
        CentreSearch { threads, ..self }
    }

    fn cost(&self, c: [f64; 3]) -> u64 {
        let q: Option<Vec<Spherical>> =
            self.sample.iter().map(|p| quantise([p[0] - c[0], p[1] - c[1], p[2] - c[2]], self.step)).collect();
        let Some(q) = q else { return u64::MAX };
        if self.window > 1 {
            return window_cost(&q, self.window);
        }
        let s = azimuth_step(&q, 1);
        (0..q.len()).map(|j| residual_bits(&residuals(&q, j, 1, s))).sum()
    }

    /// Bytes of the runs in the beam layout about `c`, the sensor's beams found from them about `c`
    /// (`u64::MAX` where no beams are found): the cost of a centre for a sweep not written ring
    /// after ring.
    fn beam_cost(&self, c: [f64; 3]) -> u64 {
        let (points, ends) = &self.runs;
        let Some(beams) = sensor::find(points, c) else { return u64::MAX };
        let q: Option<Vec<Spherical>> =
            points.iter().map(|p| quantise([p[0] - c[0], p[1] - c[1], p[2] - c[2]], self.step)).collect();
        let Some(q) = q else { return u64::MAX };
        let runs: Vec<(usize, usize)> = ends.iter().scan(0, |s, &e| Some((std::mem::replace(s, e), e))).collect();
        let bytes = parallel_map(&runs, self.threads, |&(s, e)| {
            super::encode_chunk_beams(c, &q[s..e], None, beams.chunk(s, e)).len() as u64
        });
        bytes.iter().sum()
    }

    fn rounded(&self, c: [f64; 3]) -> [f64; 3] {
        c.map(|v| (v / self.step).round() * self.step)
    }

    /// Whether the sweep's points do not follow their beam's previous shot (written column after
    /// column, staggered): then the beam layout may pay, and the centre is the start whose beam
    /// layout costs least.
    pub fn beam_ordered(&self) -> bool {
        self.window > 1
    }

    /// For a sweep not written ring after ring: bits a point of the runs in the beam layout about
    /// the best start (before the search moves from it).
    pub fn beam_bits_per_point(&self) -> f64 {
        self.start_cost as f64 * 8.0 / self.runs.0.len().max(1) as f64
    }

    /// Whether the sensor's beams were found about the best start (a sweep not written ring after ring).
    pub fn start_has_beams(&self) -> bool {
        self.beam_ordered() && self.start_cost != u64::MAX
    }

    /// The best start, before any search.
    pub fn rough(&self) -> [f64; 3] {
        self.rounded(self.start)
    }

    /// The centre the search ends at.
    pub fn refine(&self) -> [f64; 3] {
        self.refine_from(self.start, self.start_cost, self.delta)
    }

    /// For a sweep not written ring after ring: the centre the search's moves end at from `start`.
    pub fn refine_about(&self, start: [f64; 3]) -> [f64; 3] {
        self.refine_from(start, self.beam_cost(start), 2.0)
    }

    fn refine_from(&self, start: [f64; 3], start_cost: u64, delta: f64) -> [f64; 3] {
        // Beams are found again at each move: fewer, coarser moves.
        let (cost, last): (&dyn Fn([f64; 3]) -> u64, f64) = match self.window {
            1 => (&|c| self.cost(c), 1.0 / 64.0),
            _ => (&|c| self.beam_cost(c), 1.0 / 8.0),
        };
        let (mut c, mut best) = (start, start_cost);
        let mut delta = if self.window == 1 { delta } else { delta.min(2.0) };
        while delta >= last {
            for a in 0..3 {
                for sign in [1.0, -1.0] {
                    loop {
                        let mut t = c;
                        t[a] += sign * delta;
                        let k = cost(t);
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
