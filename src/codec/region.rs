//! Region queries (spec §6.1): decode only the chunks whose box can hold points of an
//! axis-aligned box, and keep the points inside it.

use crate::container::raw::IndexEntry;
use crate::container::{self, Header};

/// An axis-aligned box of world coordinates, bounds included. A bound may be infinite (a 2D
/// region leaves z unbounded), never NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    min: [f64; 3],
    max: [f64; 3],
}

/// Why a region is not one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegionError {
    #[error("region bound {axis}{which} is NaN")]
    NaN { axis: char, which: &'static str },
    #[error("region {axis}min {min} is above {axis}max {max}")]
    Inverted { axis: char, min: f64, max: f64 },
    #[error("a region is xmin,ymin,xmax,ymax or xmin,ymin,zmin,xmax,ymax,zmax, not {0:?}")]
    Syntax(String),
}

const AXES: [char; 3] = ['x', 'y', 'z'];

/// How far a decoded point may lie outside its voxel, in steps: a refined direct point stays
/// within 0.5 + 0.3 √2 steps of its cell's centre per axis (spec §10.1), so within 0.43 of its
/// voxel; with a density table's square (half side at most 0.5, §10.3) within 0.71. One step
/// leaves room for the rounding of `origin + c × step` (spec §6.1).
const MARGIN_STEPS: f64 = 1.0;
/// The margin in a scan-order file of 1.13 or later, whose points ring filter 1 may have moved
/// (spec §6.1, §10.5).
const RING_MARGIN_STEPS: f64 = 2.0;

impl Region {
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Result<Region, RegionError> {
        for a in 0..3 {
            for (v, which) in [(min[a], "min"), (max[a], "max")] {
                if v.is_nan() {
                    return Err(RegionError::NaN { axis: AXES[a], which });
                }
            }
            if min[a] > max[a] {
                return Err(RegionError::Inverted { axis: AXES[a], min: min[a], max: max[a] });
            }
        }
        Ok(Region { min, max })
    }

    /// Parses `xmin,ymin,xmax,ymax` (z unbounded) or `xmin,ymin,zmin,xmax,ymax,zmax`.
    pub fn parse(s: &str) -> Result<Region, RegionError> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| RegionError::Syntax(s.to_owned()))?;
        match v[..] {
            [x0, y0, x1, y1] => Region::new([x0, y0, f64::NEG_INFINITY], [x1, y1, f64::INFINITY]),
            [x0, y0, z0, x1, y1, z1] => Region::new([x0, y0, z0], [x1, y1, z1]),
            _ => Err(RegionError::Syntax(s.to_owned())),
        }
    }

    pub fn min(&self) -> [f64; 3] {
        self.min
    }

    pub fn max(&self) -> [f64; 3] {
        self.max
    }

    /// Whether `p` lies in the region (bounds included).
    pub fn contains(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|a| self.min[a] <= p[a] && p[a] <= self.max[a])
    }

    /// Whether chunk `e`'s points can lie in the region: its voxels' box (spec §6), widened by
    /// what refinement may move a point (§10.1), meets it. A learned piece's points are not
    /// bounded by its voxel (§8.5.2), so in a file that may hold learned voxels (a model hash)
    /// every chunk can.
    pub fn may_hold(&self, h: &Header, e: &IndexEntry) -> bool {
        if h.model_hash.iter().any(|&b| b != 0) {
            return true;
        }
        // Spec §10.5: a point that ring filter 1 moved lies within its spherical cell, up to 1.73
        // steps from its input, so up to that far outside the grid where its box was clamped.
        let ring_filtered = h.is_scan() && h.version_minor >= container::SCAN_REFINEMENT_MINOR;
        let margin = if ring_filtered { RING_MARGIN_STEPS } else { MARGIN_STEPS } * h.step;
        let (lo, hi) = chunk_box(h, e);
        (0..3).all(|a| lo[a] - margin <= self.max[a] && self.min[a] <= hi[a] + margin)
    }
}

/// The box of world coordinates chunk `e`'s voxels cover (spec §6): from the lowest corner of
/// `voxel_min` to the highest of `voxel_max`.
pub fn chunk_box(h: &Header, e: &IndexEntry) -> ([f64; 3], [f64; 3]) {
    let side = |a: usize| f64::from(h.voxel_cells[a]) * h.step;
    let lo = std::array::from_fn(|a| h.origin[a] + f64::from(e.voxel_min[a]) * side(a));
    let hi = std::array::from_fn(|a| h.origin[a] + (f64::from(e.voxel_max[a]) + 1.0) * side(a));
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::decoder::decode_chunks;
    use crate::codec::{encode, DecodeOptions, EncodeOptions};
    use crate::{Budget, Limits};

    /// The claim `may_hold` rests on: every point a chunk decodes, refined (§10.1) or added by a
    /// density table (§10.3), lies within half a step of the chunk's voxels' box (`MARGIN_STEPS`
    /// allows a whole step).
    #[test]
    fn decoded_points_stay_within_half_a_step_of_their_chunks_box() {
        let bytes = std::fs::read("testdata/ouster-os0-32.bin").unwrap();
        let cloud = crate::formats::kitti::read(&bytes, &Budget::new(Limits::default())).unwrap();
        let (mut settings, mut tables) = (0, 0);
        for step in [0.01, 0.05, 0.2, 0.4] {
            for merge in [false, true] {
                let opts = EncodeOptions { step, merge_duplicates: merge, chunk_points: 1000, ..Default::default() };
                let file = encode(&cloud, &opts).unwrap();
                let index = crate::container::parse(&file, &Budget::new(Limits::default())).unwrap();
                let h = &index.header;
                settings += index.refine.is_some() as usize;
                tables += index.density.is_some() as usize;
                let parts = decode_chunks(&file, &DecodeOptions::default()).unwrap().parts;
                assert_eq!(parts.len(), index.chunks.len());
                assert!(parts.len() >= 2, "step {step}: {} chunks", parts.len());
                for (i, part) in &parts {
                    let (lo, hi) = chunk_box(h, &index.chunks[*i].entry);
                    for p in &part.positions {
                        for a in 0..3 {
                            let inside = lo[a] - 0.5 * step <= p[a] && p[a] <= hi[a] + 0.5 * step;
                            assert!(inside, "step {step} merge {merge} chunk {i}: {p:?} axis {a}");
                        }
                    }
                }
            }
        }
        assert!(settings >= 4, "the refinement filter was on in only {settings} settings");
        assert!(tables >= 1, "no setting wrote a density table");
    }

    #[test]
    fn parses_2d_and_3d_regions() {
        let r = Region::parse("1,2,3,4").unwrap();
        assert_eq!(r.min(), [1.0, 2.0, f64::NEG_INFINITY]);
        assert_eq!(r.max(), [3.0, 4.0, f64::INFINITY]);
        let r = Region::parse(" -1.5, 2, -3 ,4,5,6e1").unwrap();
        assert_eq!((r.min(), r.max()), ([-1.5, 2.0, -3.0], [4.0, 5.0, 60.0]));
        assert!(r.contains(&[-1.5, 5.0, 60.0]), "bounds are included");
        assert!(!r.contains(&[-1.6, 5.0, 0.0]));
    }

    #[test]
    fn rejects_what_is_not_a_region() {
        for bad in ["", "1,2,3", "1,2,3,4,5", "1,2,3,4,5,6,7", "a,2,3,4", "1,,3,4"] {
            assert!(matches!(Region::parse(bad), Err(RegionError::Syntax(_))), "{bad:?}");
        }
        assert_eq!(Region::parse("0,5,1,4"), Err(RegionError::Inverted { axis: 'y', min: 5.0, max: 4.0 }));
        assert_eq!(Region::parse("0,0,NaN,1,1,1"), Err(RegionError::NaN { axis: 'z', which: "min" }));
        let msg = Region::parse("0,5,1,4").unwrap_err().to_string();
        assert!(msg.contains("ymin 5") && msg.contains("ymax 4"), "{msg}");
    }
}
