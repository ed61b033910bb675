//! Ring filter 1 (spec §10.5, format 1.13): where, inside its spherical cell, a scan-order point is
//! put back, from the points of its own ring (the same beam's shots before and after it in the
//! chunk).
//!
//! A beam's azimuth advances by one shot step each shot and its elevation barely moves, so the
//! point halfway between a point's i-th neighbours on either side of its ring says on which side of
//! its cell the measured point lay far better than the cell's centre does; its range, on smooth
//! surfaces, too. For each coordinate (range, elevation, azimuth) the filter forms the second
//! differences of the point against its three pairs of neighbours, sorts each pair by the size of
//! that difference against the point's own unit (or leaves it out when it is larger, an edge, a
//! dropped shot, the ring's end), and moves the point by an integer-weighted sum of them: one
//! weight per pair for each of the 125 ways the three pairs can fall (`spec/tables/ring-1.txt`,
//! fitted by least squares on KITTI `train`: `examples/train_ring_filter.rs`). The move is clipped
//! to half the point's unit, so a point never leaves its cell. Integer arithmetic throughout; only
//! the final position is computed in f64 as §10.4 does.

use std::sync::OnceLock;

use super::{angle_bits, Spherical, FINE_BITS};

/// The `rfin` byte that names ring filter 1 in a scan-order file (spec §10.1, §10.5).
pub const FILTER_RING_1: u8 = 4;
/// Pairs of ring neighbours: the i-th shot before and after, i = 1..=PAIRS.
pub const PAIRS: usize = 3;
/// A point and its pairs.
const WINDOW: usize = 2 * PAIRS + 1;
/// A pair's class is the first of these, in quarters of the point's unit, that bounds four times
/// its second difference; beyond the last the pair is left out.
pub const CLASS_EDGES: [i64; 4] = [2, 4, 8, 16];
/// States of a pair: left out (0), or its class plus one.
pub const STATES: usize = CLASS_EDGES.len() + 1;
/// Ways the three pairs can fall: pattern = s_1 + 5 s_2 + 25 s_3.
pub const PATTERNS: usize = STATES * STATES * STATES;
/// Weights are in units of 2^-16.
pub const WEIGHT_SHIFT: u32 = 16;
/// A range in fine units: 2^-8 step.
pub const RANGE_FINE_BITS: u32 = 8;
/// Scratch bytes per point while a chunk is filtered: in the beam layout, its beam (2) and its
/// place among the chunk's points sorted by beam (8) (spec §9.2).
pub const SCRATCH_BYTES_PER_POINT: u64 = 10;

/// The table's text, normative (spec §10.5).
pub const TABLE_TEXT: &str = include_str!("../../../spec/tables/ring-1.txt");
/// Its SHA-256, as spec §10.5 gives it.
pub const TABLE_SHA256: &str = "435e0a25fcac368de301c937278ef8893d2ff86635a4e4616ea74d4b8bc7f5bc";

/// Ring filter 1's weights: per coordinate (range, elevation, azimuth), per pattern, per pair.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RingFilter {
    weights: Vec<[[i32; PAIRS]; PATTERNS]>,
}

/// Which points of a chunk are one ring: those a fixed lag apart (the lag layout), or those of
/// one beam (the beam layout), each ring in chunk order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rings {
    Lag(usize),
    Beams(Vec<u16>),
}

/// A point's coordinates in fine units (range in 2^-8 step, angles in 2^-24 rad) and each one's
/// unit, the size of its cell in those units.
pub fn fine_coordinates(s: &Spherical) -> ([i64; 3], [i64; 3]) {
    let shift = FINE_BITS - angle_bits(s.range);
    let unit = 1i64 << shift;
    ([s.range << RANGE_FINE_BITS, s.elevation << shift, s.azimuth << shift], [1 << RANGE_FINE_BITS, unit, unit])
}

/// Spec §10.5: the state of a pair (0 left out, else its class plus one) from its second
/// difference `p` and the point's unit `u`, as the spec words it.
pub fn pair_state(p: i64, u: i64) -> usize {
    CLASS_EDGES.iter().position(|&t| 4 * p.abs() <= t * u).map_or(0, |c| c + 1)
}

/// [`pair_state`] for a unit of 2^`shift`: with edges 2^(c + 1) quarters of a unit, 4|p| ≤
/// 2^(c + 1) u is ceil(2|p| / u) ≤ 2^c.
#[inline]
fn pair_state_shift(p: i64, shift: u32) -> usize {
    let v = (2 * p.unsigned_abs() + (1 << shift) - 1) >> shift;
    let c = 64 - v.saturating_sub(1).leading_zeros() as usize;
    if c < CLASS_EDGES.len() {
        c + 1
    } else {
        0
    }
}

/// The shifts of the units of fine coordinates `f` (range, elevation, azimuth).
#[inline]
fn unit_shifts(f: &[i64; 3]) -> [u32; 3] {
    let shift = FINE_BITS - angle_bits(f[0] >> RANGE_FINE_BITS);
    [RANGE_FINE_BITS, shift, shift]
}

/// Spec §10.5: for coordinate `a` of the point at place `t` of its ring `ring` (fine
/// coordinates), the pattern and the second differences of its pairs (0 for a pair left out).
pub fn features(ring: &[[i64; 3]], t: usize, a: usize) -> (usize, [i64; PAIRS]) {
    let shift = unit_shifts(&ring[t])[a];
    let mut pattern = 0;
    let mut p = [0; PAIRS];
    for i in (1..=PAIRS).rev() {
        let mut state = 0;
        if t >= i && t + i < ring.len() {
            let d = ring[t + i][a] + ring[t - i][a] - 2 * ring[t][a];
            state = pair_state_shift(d, shift);
            if state > 0 {
                p[i - 1] = d;
            }
        }
        pattern = pattern * STATES + state;
    }
    (pattern, p)
}

impl RingFilter {
    /// Ring filter 1, from the spec's table; `None` only if the table is malformed (a test
    /// checks that it is not).
    pub fn get() -> Option<&'static RingFilter> {
        static FILTER: OnceLock<Option<RingFilter>> = OnceLock::new();
        FILTER.get_or_init(|| RingFilter::parse(TABLE_TEXT)).as_ref()
    }

    /// Parses a table: after `#` lines, `3 × PATTERNS` lines `a pattern w_1 w_2 w_3` in order of
    /// coordinate then pattern, each weight of magnitude at most 2^20 and 0 for a pair the
    /// pattern leaves out. `None` if it is not exactly that.
    pub fn parse(text: &str) -> Option<RingFilter> {
        let mut weights = vec![[[0i32; PAIRS]; PATTERNS]; 3];
        let mut lines = text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty());
        for (a, table) in weights.iter_mut().enumerate() {
            for (pattern, row) in table.iter_mut().enumerate() {
                let v: Vec<i64> = lines.next()?.split_whitespace().map(|t| t.parse().ok()).collect::<Option<_>>()?;
                let [c, pat, ref w @ ..] = v[..] else { return None };
                if c != a as i64 || pat != pattern as i64 || w.len() != PAIRS {
                    return None;
                }
                for (i, &w) in w.iter().enumerate() {
                    let left_out = pattern / STATES.pow(i as u32) % STATES == 0;
                    if w.abs() > 1 << 20 || (left_out && w != 0) {
                        return None;
                    }
                    row[i] = w as i32;
                }
            }
        }
        lines.next().is_none().then_some(RingFilter { weights })
    }

    /// Spec §10.5: the fine coordinates of the point at place `t` of `ring`, moved.
    pub fn refine_at(&self, ring: &[[i64; 3]], t: usize) -> [i64; 3] {
        let mut window = [[0i64; 3]; WINDOW];
        for (k, w) in window.iter_mut().enumerate() {
            if let Some(f) = (t + k).checked_sub(PAIRS).and_then(|s| ring.get(s)) {
                *w = *f;
            }
        }
        self.refine_window(&window, t.min(PAIRS), (ring.len() - 1 - t).min(PAIRS))
    }

    /// The point `w[PAIRS]` moved, from its ring neighbours `w[PAIRS ± i]`, of which the first
    /// `before` and `after` exist.
    #[inline]
    fn refine_window(&self, w: &[[i64; 3]; WINDOW], before: usize, after: usize) -> [i64; 3] {
        let f = w[PAIRS];
        let shifts = unit_shifts(&f);
        let exists = before.min(after);
        let mut out = f;
        for a in 0..3 {
            let mut pattern = 0;
            let mut p = [0; PAIRS];
            for i in (1..=PAIRS).rev() {
                let mut state = 0;
                if i <= exists {
                    let d = w[PAIRS + i][a] + w[PAIRS - i][a] - 2 * f[a];
                    state = pair_state_shift(d, shifts[a]);
                    p[i - 1] = if state > 0 { d } else { 0 };
                }
                pattern = pattern * STATES + state;
            }
            let w = &self.weights[a][pattern];
            let sum = i64::from(w[0]) * p[0] + i64::from(w[1]) * p[1] + i64::from(w[2]) * p[2];
            let half = (1i64 << shifts[a]) >> 1;
            out[a] += ((sum + (1 << (WEIGHT_SHIFT - 1))) >> WEIGHT_SHIFT).clamp(-half, half);
        }
        out
    }

    /// Moves the points of one ring (`members`, indices into `points`, in ring order), calling
    /// `put(j, f)` for each: a window of the last seven points slides along the ring, each held
    /// twice so that any seven consecutive ones lie side by side.
    fn refine_ring(
        &self,
        points: &[Spherical],
        members: impl Iterator<Item = usize>,
        put: &mut impl FnMut(usize, [i64; 3]),
    ) {
        let mut fine = [[0i64; 3]; 2 * WINDOW];
        let mut index = [0usize; WINDOW];
        let mut n = 0;
        let mut emit = |fine: &[[i64; 3]; 2 * WINDOW], index: &[usize; WINDOW], t: usize, after: usize| {
            // Places t - 3 ..= t + 3, held at place % 7 (and 7 on).
            let s = (t + WINDOW - PAIRS) % WINDOW;
            let window: &[[i64; 3]; WINDOW] = fine[s..s + WINDOW].try_into().unwrap_or(&[[0; 3]; WINDOW]);
            put(index[t % WINDOW], self.refine_window(window, t.min(PAIRS), after));
        };
        for j in members {
            let f = fine_coordinates(&points[j]).0;
            fine[n % WINDOW] = f;
            fine[n % WINDOW + WINDOW] = f;
            index[n % WINDOW] = j;
            n += 1;
            if n > PAIRS {
                emit(&fine, &index, n - 1 - PAIRS, PAIRS);
            }
        }
        for t in n.saturating_sub(PAIRS)..n {
            emit(&fine, &index, t, n - 1 - t);
        }
    }

    /// Spec §10.5: calls `put(j, f)` with the moved fine coordinates `f` of every point `j` of a
    /// chunk (`points`, its rings `rings`), ring by ring.
    pub fn refine_each(&self, points: &[Spherical], rings: &Rings, mut put: impl FnMut(usize, [i64; 3])) {
        match rings {
            Rings::Lag(lag) => {
                let lag = (*lag).clamp(1, points.len().max(1));
                for c in 0..lag {
                    self.refine_ring(points, (c..points.len()).step_by(lag), &mut put);
                }
            }
            Rings::Beams(beam_of) => {
                // The chunk's points sorted by beam (a counting sort), each beam's in chunk order.
                let count = beam_of.iter().map(|&b| b as usize + 1).max().unwrap_or(0);
                let mut start = vec![0usize; count + 1];
                for &b in beam_of {
                    start[b as usize + 1] += 1;
                }
                for b in 0..count {
                    start[b + 1] += start[b];
                }
                let mut order = vec![0usize; beam_of.len()];
                let mut next = start.clone();
                for (j, &b) in beam_of.iter().enumerate() {
                    order[next[b as usize]] = j;
                    next[b as usize] += 1;
                }
                for b in 0..count {
                    self.refine_ring(points, order[start[b]..start[b + 1]].iter().copied(), &mut put);
                }
            }
        }
    }

    /// Spec §10.5: every point of a chunk in fine coordinates, moved.
    pub fn refine(&self, points: &[Spherical], rings: &Rings) -> Vec<[i64; 3]> {
        let mut out = vec![[0i64; 3]; points.len()];
        self.refine_each(points, rings, |j, f| out[j] = f);
        out
    }

    /// The positions (metres) of a chunk's points about `centre`, moved (spec §10.5).
    pub fn positions(&self, centre: [f64; 3], points: &[Spherical], rings: &Rings, step: f64) -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; points.len()];
        self.refine_each(points, rings, |j, f| out[j] = fine_position(centre, f, step));
        out
    }
}

/// Spec §10.5: the position of fine coordinates `f` about `centre`, as §10.4 places a point
/// (the same formula with R = f64(f_r) / 2^8 × step and angles f64(f) / 2^24, exact divisions):
/// for a point the filter leaves where it was, §10.4's position bit for bit.
pub fn fine_position(centre: [f64; 3], f: [i64; 3], step: f64) -> [f64; 3] {
    let r = f[0] as f64 / (1u64 << RANGE_FINE_BITS) as f64 * step;
    let unit = (1u64 << FINE_BITS) as f64;
    let (st, ct) = (f[1] as f64 / unit).sin_cos();
    let (sf, cf) = (f[2] as f64 / unit).sin_cos();
    [centre[0] + r * ct * cf, centre[1] + r * ct * sf, centre[2] + r * st]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::scan::{position, quantise};

    #[test]
    fn the_table_is_the_one_the_spec_names() {
        use sha2::{Digest, Sha256};
        let digest = Sha256::digest(TABLE_TEXT.as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, TABLE_SHA256);
        let spec = include_str!("../../../spec/10-reconstruction.md");
        assert!(spec.contains(TABLE_SHA256), "spec §10.5 gives the table's hash");
    }

    #[test]
    fn the_table_parses_and_a_malformed_one_does_not() {
        let f = RingFilter::get().expect("spec/tables/ring-1.txt parses");
        assert_eq!(f.weights.len(), 3);
        // A weight on a pair that the pattern leaves out (pattern 0 leaves out all three).
        let first = TABLE_TEXT.lines().find(|l| l.starts_with("0 0 ")).unwrap_or_default();
        assert!(RingFilter::parse(&TABLE_TEXT.replacen(first, "0 0 1 0 0", 1)).is_none());
        assert!(RingFilter::parse(&format!("{TABLE_TEXT}\n0 0 0 0 0\n")).is_none());
        assert!(RingFilter::parse(&TABLE_TEXT.replacen(first, "0 1 0 0 0", 1)).is_none());
    }

    #[test]
    fn the_pair_state_by_shifts_is_the_spec_s() {
        for shift in 0..=24u32 {
            let u = 1i64 << shift;
            for p in
                (-9 * u - 3..=9 * u + 3).step_by((u as usize / 64).max(1)).chain([u / 2, u / 2 + 1, 4 * u, 4 * u + 1])
            {
                assert_eq!(pair_state_shift(p, shift), pair_state(p, u), "p {p} u {u}");
            }
        }
    }

    #[test]
    fn an_unmoved_point_is_where_section_10_4_puts_it() {
        let centre = [1.5, -2.25, 0.125];
        for (i, step) in [0.01, 0.05, 0.2].into_iter().enumerate() {
            let s = quantise([12.3 + i as f64, -4.56, 0.789], step).unwrap_or(Spherical {
                range: 0,
                elevation: 0,
                azimuth: 0,
            });
            assert_eq!(fine_position(centre, fine_coordinates(&s).0, step), position(centre, s, step));
        }
    }

    #[test]
    fn points_stay_in_their_cells_and_rings_are_found_by_lag_and_beam() {
        let f = RingFilter::get().expect("table");
        // Two rings of a rotating beam with jittered ranges, interleaved (lag 2) and by beam.
        let step = 0.05;
        let points: Vec<Spherical> = (0..400)
            .map(|j| {
                let (ring, shot) = (j % 2, j / 2);
                let a = shot as f64 * 0.0031 + 0.001 * ((j * 7919) % 13) as f64 / 13.0;
                let e = -0.1 + 0.02 * ring as f64;
                let r = 15.0 + 0.3 * (shot as f64 * 0.05).sin();
                quantise([r * e.cos() * a.cos(), r * e.cos() * a.sin(), r * e.sin()], step).unwrap_or(Spherical {
                    range: 0,
                    elevation: 0,
                    azimuth: 0,
                })
            })
            .collect();
        let by_lag = f.refine(&points, &Rings::Lag(2));
        let by_beam = f.refine(&points, &Rings::Beams((0..400).map(|j| (j % 2) as u16).collect()));
        assert_eq!(by_lag, by_beam);
        // The sliding window against the spec's wording, ring by ring (short rings included).
        for (ring_len, c) in [(200, 0), (200, 1)] {
            let ring: Vec<[i64; 3]> = (0..ring_len).map(|t| fine_coordinates(&points[2 * t + c]).0).collect();
            for t in 0..ring_len {
                let (_, u) = fine_coordinates(&points[2 * t + c]);
                let spec: [i64; 3] = std::array::from_fn(|a| {
                    let (pattern, p) = features(&ring, t, a);
                    let sum: i64 = (0..PAIRS).map(|i| i64::from(f.weights[a][pattern][i]) * p[i]).sum();
                    ring[t][a] + ((sum + (1 << 15)) >> 16).clamp(-(u[a] >> 1), u[a] >> 1)
                });
                assert_eq!(f.refine_at(&ring, t), spec, "place {t}");
                assert_eq!(by_lag[2 * t + c], spec, "place {t}");
            }
        }
        for n in 1..=8 {
            let short = &points[..n];
            let ring: Vec<[i64; 3]> = short.iter().map(|p| fine_coordinates(p).0).collect();
            let want: Vec<[i64; 3]> = (0..n).map(|t| f.refine_at(&ring, t)).collect();
            assert_eq!(f.refine(short, &Rings::Lag(1)), want, "{n} points");
        }
        let mut moved = 0;
        for (p, g) in points.iter().zip(&by_lag) {
            let (f0, u) = fine_coordinates(p);
            for a in 0..3 {
                assert!((g[a] - f0[a]).abs() <= u[a] / 2, "{p:?} -> {g:?}");
                moved += (g[a] != f0[a]) as usize;
            }
        }
        assert!(moved > 300, "{moved} coordinates moved");
    }
}
