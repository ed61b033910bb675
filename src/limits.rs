//! Resource budget for decoding untrusted input (spec §9).
//!
//! Every allocation whose size comes from a number read from a file is charged to a [`Budget`]
//! before it is made, so a hostile header that claims 2^40 points fails with
//! [`LimitExceeded`] instead of exhausting memory. Size arithmetic is overflow-checked.

use std::cell::Cell;

/// Upper bounds applied while reading untrusted files. The defaults admit a 100 M point tile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Most points one cloud / one `.pct` may hold.
    pub max_points: u64,
    /// Most voxels one `.pct` may hold.
    pub max_voxels: u64,
    /// Most bytes one section (stored or decompressed) may hold.
    pub max_section_bytes: u64,
    /// Most bytes all file-sized allocations together may take.
    pub max_alloc_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_points: 100_000_000,
            max_voxels: 50_000_000,
            max_section_bytes: 1 << 32,
            max_alloc_bytes: 16 << 30,
        }
    }
}

impl Limits {
    /// Small limits for fuzzing and tests: anything bigger is a finding, not a workload.
    pub fn fuzzing() -> Self {
        Limits { max_points: 1 << 20, max_voxels: 1 << 18, max_section_bytes: 64 << 20, max_alloc_bytes: 256 << 20 }
    }
}

/// A limit that a file asked us to exceed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("limit exceeded: {what} needs {requested}, the limit is {limit}")]
pub struct LimitExceeded {
    /// What was being sized, e.g. "points" or "bytes of section CHNK".
    pub what: &'static str,
    pub requested: u64,
    pub limit: u64,
}

/// Tracks the bytes charged against [`Limits::max_alloc_bytes`] while decoding one input.
#[derive(Debug)]
pub struct Budget {
    pub limits: Limits,
    used: Cell<u64>,
}

impl Budget {
    pub fn new(limits: Limits) -> Self {
        Budget { limits, used: Cell::new(0) }
    }

    /// Charges `count * elem_size` bytes for `what`; fails if the product overflows or the total
    /// would pass the allocation limit.
    pub fn charge(&self, what: &'static str, count: u64, elem_size: u64) -> Result<(), LimitExceeded> {
        let limit = self.limits.max_alloc_bytes;
        let bytes = count.checked_mul(elem_size).ok_or(LimitExceeded { what, requested: u64::MAX, limit })?;
        let total = self.used.get().checked_add(bytes).ok_or(LimitExceeded { what, requested: u64::MAX, limit })?;
        if total > limit {
            return Err(LimitExceeded { what, requested: total, limit });
        }
        self.used.set(total);
        Ok(())
    }

    /// Checks a point count against [`Limits::max_points`] and charges its f64 positions.
    pub fn charge_points(&self, count: u64) -> Result<(), LimitExceeded> {
        check("points", count, self.limits.max_points)?;
        self.charge("point positions", count, 24)
    }

    /// Bytes charged so far.
    pub fn used(&self) -> u64 {
        self.used.get()
    }
}

/// What is left of the limits for points that parallel workers add after the [`Budget`] was last
/// charged (spec §10.3's added points, known only as each chunk is decoded): each worker reserves
/// before it allocates. Whether the total fits does not depend on the order, and neither does
/// [`SharedReserve::exceeded`], which the caller reports instead of the worker that hit the limit.
#[derive(Debug)]
pub struct SharedReserve {
    what: &'static str,
    elem_size: u64,
    /// Points counted before (the ones the budget knows of), and the limits' room beside them.
    base_points: u64,
    base_bytes: u64,
    points_left: std::sync::atomic::AtomicU64,
    bytes_left: std::sync::atomic::AtomicU64,
    /// Every count asked for, granted or not.
    asked: std::sync::atomic::AtomicU64,
    limits: Limits,
}

impl SharedReserve {
    /// Room for points of `elem_size` bytes each (named `what` in errors) beside `budget`'s
    /// charges and the `points` it already counted.
    pub fn left_by(budget: &Budget, points: u64, what: &'static str, elem_size: u64) -> Self {
        let l = budget.limits;
        SharedReserve {
            what,
            elem_size,
            base_points: points,
            base_bytes: budget.used(),
            points_left: l.max_points.saturating_sub(points).into(),
            bytes_left: l.max_alloc_bytes.saturating_sub(budget.used()).into(),
            asked: 0.into(),
            limits: l,
        }
    }

    /// Reserves `count` more points; `false` when they do not fit (see [`Self::exceeded`]).
    pub fn reserve(&self, count: u64) -> bool {
        use std::sync::atomic::Ordering::Relaxed;
        self.asked.fetch_add(count, Relaxed);
        let take =
            |left: &std::sync::atomic::AtomicU64, n: u64| left.fetch_update(Relaxed, Relaxed, |v| v.checked_sub(n));
        if take(&self.points_left, count).is_err() {
            return false;
        }
        if take(&self.bytes_left, count.saturating_mul(self.elem_size)).is_err() {
            self.points_left.fetch_add(count, Relaxed);
            return false;
        }
        true
    }

    /// Once every worker has asked: the limit all they asked for passes, if any.
    pub fn exceeded(&self) -> Option<LimitExceeded> {
        let asked = self.asked.load(std::sync::atomic::Ordering::Relaxed);
        let points = self.base_points.saturating_add(asked);
        let bytes = self.base_bytes.saturating_add(asked.saturating_mul(self.elem_size));
        if points > self.limits.max_points {
            Some(LimitExceeded { what: self.what, requested: points, limit: self.limits.max_points })
        } else if bytes > self.limits.max_alloc_bytes {
            Some(LimitExceeded { what: self.what, requested: bytes, limit: self.limits.max_alloc_bytes })
        } else {
            None
        }
    }
}

/// `Err` when `value > limit`.
pub fn check(what: &'static str, value: u64, limit: u64) -> Result<(), LimitExceeded> {
    if value > limit {
        Err(LimitExceeded { what, requested: value, limit })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_reserves_fail_by_the_total_whatever_the_order() {
        let b = Budget::new(Limits { max_points: 100, max_alloc_bytes: 10_000, ..Limits::default() });
        b.charge("x", 1, 1000).unwrap();
        for order in [[30u64, 40, 20], [20, 40, 30]] {
            let r = SharedReserve::left_by(&b, 10, "added", 10);
            assert!(order.iter().all(|&n| r.reserve(n)), "90 of 90 fit");
            assert!(r.exceeded().is_none());
            assert!(!r.reserve(1));
            assert_eq!(r.exceeded(), Some(LimitExceeded { what: "added", requested: 101, limit: 100 }));
        }
        // Bytes: 9000 left at 100 a point, so 90 points, whatever the point limit leaves.
        let r = SharedReserve::left_by(&b, 0, "added", 100);
        assert!(r.reserve(90) && !r.reserve(1));
        assert_eq!(r.exceeded(), Some(LimitExceeded { what: "added", requested: 10_100, limit: 10_000 }));
    }

    #[test]
    fn budget_rejects_overflow_and_excess() {
        let b = Budget::new(Limits { max_alloc_bytes: 1000, ..Limits::default() });
        assert!(b.charge("a", 10, 50).is_ok());
        assert_eq!(b.used(), 500);
        let e = b.charge("b", 11, 50).unwrap_err();
        assert_eq!(e.requested, 1050);
        assert!(b.charge("c", u64::MAX, 2).is_err());
        assert_eq!(b.used(), 500, "failed charges cost nothing");
    }

    #[test]
    fn point_limit_named_in_error() {
        let b = Budget::new(Limits { max_points: 5, ..Limits::default() });
        let e = b.charge_points(6).unwrap_err();
        assert!(e.to_string().contains("points"), "{e}");
    }
}
