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

/// What is left of the limits for allocations that parallel workers make after the [`Budget`]
/// was last charged (spec §10.3's added points, known only as each chunk is decoded): each worker
/// reserves before it allocates, whatever the order, so the total stays within the limits.
#[derive(Debug)]
pub struct SharedReserve {
    points: std::sync::atomic::AtomicU64,
    bytes: std::sync::atomic::AtomicU64,
    limits: Limits,
}

impl SharedReserve {
    /// What `budget`'s limits leave beside its charges and the `points` already counted.
    pub fn left_by(budget: &Budget, points: u64) -> Self {
        let l = budget.limits;
        SharedReserve {
            points: l.max_points.saturating_sub(points).into(),
            bytes: l.max_alloc_bytes.saturating_sub(budget.used()).into(),
            limits: l,
        }
    }

    /// Reserves `count` more points of `elem_size` bytes each, or fails naming `what`.
    pub fn reserve(&self, what: &'static str, count: u64, elem_size: u64) -> Result<(), LimitExceeded> {
        use std::sync::atomic::Ordering::Relaxed;
        let take =
            |left: &std::sync::atomic::AtomicU64, n: u64| left.fetch_update(Relaxed, Relaxed, |v| v.checked_sub(n));
        take(&self.points, count).map_err(|_| LimitExceeded {
            what,
            requested: count,
            limit: self.limits.max_points,
        })?;
        let bytes = count.saturating_mul(elem_size);
        if take(&self.bytes, bytes).is_err() {
            self.points.fetch_add(count, Relaxed);
            return Err(LimitExceeded { what, requested: bytes, limit: self.limits.max_alloc_bytes });
        }
        Ok(())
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
