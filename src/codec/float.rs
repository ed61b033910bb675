//! `f64::round` and `f64::floor`, the same values, inlined: on x86-64 without SSE 4.1 (the
//! default target) the standard ones are calls into a library, three of them for each point
//! quantised.

/// 2^52: every f64 of this magnitude or more is an integer (or not finite).
const INTEGRAL: f64 = 4_503_599_627_370_496.0;

/// `x` rounded to the nearest integer, halves away from zero: `x.round()`, bit for bit (the
/// sign of a zero and NaN included).
#[inline]
pub(crate) fn round(x: f64) -> f64 {
    if !(x.abs() < INTEGRAL) {
        return x;
    }
    // |x| < 2^52: the cast truncates exactly, and x - t (its fraction) is exact.
    let t = (x as i64 as f64).copysign(x);
    let fraction = x - t;
    if fraction >= 0.5 {
        t + 1.0
    } else if fraction <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

/// The largest integer at most `x`: `x.floor()`, bit for bit.
#[inline]
pub(crate) fn floor(x: f64) -> f64 {
    if !(x.abs() < INTEGRAL) {
        return x;
    }
    let t = (x as i64 as f64).copysign(x);
    if t > x {
        t - 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn round_and_floor_are_the_standard_ones_bit_for_bit() {
        let half_below = 0.5 - f64::EPSILON / 4.0;
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            half_below,
            -half_below,
            1.5,
            -1.5,
            2.5,
            -2.5,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            INTEGRAL,
            -INTEGRAL,
            INTEGRAL - 0.5,
            -(INTEGRAL - 0.5),
            INTEGRAL / 2.0 + 0.5,
            -(INTEGRAL / 2.0 + 0.5),
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        // Values of every magnitude and their neighbours, from a fixed generator.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..200_000 {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            let scale = 2f64.powi((state >> 58) as i32 - 8);
            let x = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale;
            xs.extend([x, f64::from_bits(x.to_bits() + 1), f64::from_bits(x.to_bits().wrapping_sub(1))]);
            let k = (state >> 40) as f64 - (1u64 << 23) as f64;
            xs.extend([k + 0.5, k - 0.5, k + half_below, k - half_below]);
        }
        for &x in &xs {
            assert!(same(round(x), x.round()), "round({x:e}) = {} not {}", round(x), x.round());
            assert!(same(floor(x), x.floor()), "floor({x:e}) = {} not {}", floor(x), x.floor());
        }
    }
}
