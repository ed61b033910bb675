//! Cells (spec §8.10, §10.4, 1.10): a scan-order chunk that codes each point's grid cell exactly.
//! The decoder reconstructs a cell from the point's spherical coordinates by integer arithmetic
//! alone, so that every machine finds the same, and the chunk codes the correction from it to the
//! point's cell, which decodes to the input's coordinates when the input lies on the grid.

use super::{angle_bits, Spherical, FINE_BITS};
use crate::entropy::{Coder, IntModel};

/// π/2 in units of 2^-56 rad, rounded (spec §10.4).
const HALF_PI_Q56: i128 = 113_187_804_032_455_044;
/// One in the Q60 fixed point of [`sin_cos`].
const ONE_Q60: i128 = 1 << 60;

/// Spec §10.4: sine and cosine of `fine` (units of 2^-24 rad, |fine| ≤ 2^27) in units of 2^-30,
/// by integer arithmetic alone (so that every machine reconstructs the same cells): the angle in
/// units of 2^-56 rad less the nearest multiple `q` of π/2 ([`HALF_PI_Q56`]) is `t`, |t| ≤ π/4;
/// sin t and cos t are their Taylor series to t^11 and t^12 in Q60, evaluated from the innermost
/// term out, each product shifted down by 60 (rounding down) and each quotient truncated towards
/// zero, then shifted down by 30; and rotated by `q` quarter turns.
pub fn sin_cos(fine: i64) -> (i64, i64) {
    let angle = (fine as i128) << 32;
    let q = (angle + HALF_PI_Q56 / 2).div_euclid(HALF_PI_Q56);
    let x = (angle - q * HALF_PI_Q56) << 4;
    let x2 = (x * x) >> 60;
    let series = |divisors: &[i128]| divisors.iter().fold(ONE_Q60, |acc, d| ONE_Q60 - ((x2 * acc) >> 60) / d);
    let sin = ((x * series(&[110, 72, 42, 20, 6])) >> 60) >> 30;
    let cos = series(&[132, 90, 56, 30, 12, 2]) >> 30;
    let (sin, cos) = (sin as i64, cos as i64);
    match q.rem_euclid(4) {
        0 => (sin, cos),
        1 => (cos, -sin),
        2 => (-sin, -cos),
        _ => (-cos, sin),
    }
}

/// Sub-step bits of the reconstruction a cells chunk's correction is conditioned on.
const CELL_FRACTION_BITS: u32 = 8;

/// Spec §10.4 (1.10): the cell (in steps about the chunk's centre cell) a point of a cells chunk
/// is reconstructed to before its correction, and where in that cell the reconstruction fell
/// (per axis, in 1/256 step, -128..=127): range times the integer [`sin_cos`] of its angles, each
/// coordinate rounded half up.
pub fn reconstruct_cell(s: Spherical) -> ([i64; 3], [i64; 3]) {
    let shift = FINE_BITS - angle_bits(s.range);
    let (se, ce) = sin_cos(s.elevation << shift);
    let (sa, ca) = sin_cos(s.azimuth << shift);
    let r = s.range as i128;
    // Q60 steps, then 1/256 step (floor), then rounded half up to a cell.
    let q60 = [r * ce as i128 * ca as i128, r * ce as i128 * sa as i128, (r * se as i128) << 30];
    let sub = q60.map(|v| (v >> (60 - CELL_FRACTION_BITS)) as i64);
    let half = 1 << (CELL_FRACTION_BITS - 1);
    let cell = sub.map(|v| (v + half) >> CELL_FRACTION_BITS);
    (cell, std::array::from_fn(|a| sub[a] - (cell[a] << CELL_FRACTION_BITS)))
}

/// Spec §10.4 (1.10): the position in metres of cell `cell` of a chunk whose centre cell is
/// `centre_cell`: each coordinate `m = centre_cell + cell` divided by `1 / step` when that is a
/// whole number (steps such as 0.001 or 0.01: `m / 1000` is then the double nearest the decimal
/// the input wrote), else `m · step`, one IEEE double operation either way.
pub fn cell_position(centre_cell: [i64; 3], cell: [i64; 3], step: f64) -> [f64; 3] {
    let inverse = 1.0 / step;
    let whole = inverse == inverse.round() && inverse <= (1u64 << 53) as f64;
    std::array::from_fn(|a| {
        let m = (centre_cell[a] + cell[a]) as f64;
        if whole {
            m / inverse
        } else {
            m * step
        }
    })
}

/// Largest |centre / step| of a cells chunk: cells stay exact integers in a double.
const MAX_CENTRE_CELL: f64 = (1u64 << 50) as f64;
/// Largest magnitude of a cell correction.
const MAX_CORRECTION: i64 = 1 << 24;

/// Spec §10.4 (1.10): the cell a cells chunk's centre lies in: `round(centre / step)`, an error
/// when that is 2^50 or more.
pub fn centre_cell(centre: [f64; 3], step: f64) -> Result<[i64; 3], String> {
    let cells = centre.map(|c| (c / step).round());
    match cells.iter().all(|c| c.abs() < MAX_CENTRE_CELL) {
        true => Ok(cells.map(|c| c as i64)),
        false => Err(format!("centre {centre:?} is 2^50 steps or more from the origin")),
    }
}

/// The reference encoder's test for coding cells (spec §8.10, informative): each input
/// coordinate's cell `k = round(x / step)`, when every coordinate `x` is within step / 1000 of
/// `k · step` or is `k · step` rounded to single precision (a sweep stored in floats on its
/// sensor's own grid, as KITTI's raw sweeps are on 1 mm), and under 2^50 cells from the origin;
/// `None` otherwise.
pub fn grid_cells(positions: &[[f64; 3]], step: f64) -> Option<Vec<[i64; 3]>> {
    let on_grid = |x: f64, k: f64| (x - k * step).abs() <= step / 1000.0 || (k * step) as f32 == x as f32;
    positions
        .iter()
        .map(|p| {
            let cells = p.map(|x| (x / step).round());
            let on = (0..3).all(|a| cells[a].abs() < MAX_CENTRE_CELL && on_grid(p[a], cells[a]));
            on.then(|| cells.map(|c| c as i64))
        })
        .collect()
}

/// Context groups of a cells chunk's correction: per axis, where in its cell the reconstruction
/// fell, in eighths of a step.
const CORRECTION_BINS: usize = 8;

/// A cells chunk's correction models (none in other chunks): per axis, by where in its cell the
/// reconstruction fell.
#[derive(Debug, Clone)]
pub(super) struct Corrections(Vec<IntModel>);

impl Corrections {
    pub fn new(cells: bool) -> Corrections {
        Corrections(vec![IntModel::default(); if cells { 3 * CORRECTION_BINS } else { 0 }])
    }

    /// Spec §8.10: codes the correction from the cell that `point` reconstructs to, to `wanted`
    /// (the encoder's cell); returns the cell coded, an error when a correction is out of bounds.
    pub fn code<C: Coder>(&mut self, c: &mut C, point: Spherical, wanted: [i64; 3]) -> Result<[i64; 3], String> {
        let (at, fraction) = reconstruct_cell(point);
        let mut cell = [0; 3];
        for a in 0..3 {
            let bin = ((fraction[a] + 128) >> 5) as usize;
            let d = c.int(&mut self.0[a * CORRECTION_BINS + bin], wanted[a] - at[a]);
            if d.unsigned_abs() > MAX_CORRECTION as u64 {
                return Err(format!("cell correction {d} is over 2^24 steps"));
            }
            cell[a] = at[a] + d;
        }
        Ok(cell)
    }
}
