//! Which minor version of format 1 brought which feature (spec §3 `version_minor`). The writer
//! stamps a file with the oldest version that has every feature it uses, so a reader of that
//! version reads it; the reader refuses a feature in a file older than it; `pct-enc
//! --max-version` keeps to [`features_allowed`].

use super::raw::VERSION_MINOR;

/// A part of the format that a minor version added.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    /// The `rfin` section: direct points refined within their cells (spec §10.1).
    Refinement,
    /// The `dens` section: merged cells decode to their input's density (spec §10.3).
    DensityTable,
    /// Attribute bit 2: intensities coded by cell (spec §8.4).
    IntensityByCell,
    /// Attribute bit 3: classification (spec §8.6).
    Classification,
    /// Attribute bit 4: LAS returns (spec §8.7).
    Returns,
    /// Attribute bit 5: LAS classification flags (spec §8.8).
    Flags,
    /// Attribute bit 6: colour (spec §8.9).
    Colour,
    /// Partition 1: scan order (spec §8.10).
    ScanOrder,
    /// Attribute bit 7: the rest of each LAS point record (spec §8.11).
    LasFields,
    /// Scan-order chunks that name their layout, and the beam layout (spec §8.10.1).
    ScanLayouts,
    /// Scan-order chunks that code each point's grid cell exactly (spec §8.10, §10.4).
    ScanCells,
    /// LAS fields coded in each chunk's acquisition order, a path over its points (spec §8.11.9).
    LasOrder,
    /// Scan-order chunks in the shot layout: azimuth in whole shot steps (spec §8.10.2).
    ScanShots,
    /// Scan-order points moved within their cells by ring filter 1 (spec §10.5): an `rfin`
    /// section in a scan-order file.
    ScanRefinement,
    /// Partition 2: the records layout, chunks of consecutive source points in their order (spec §8.12).
    Records,
    /// Partition 3: scan order in the sensor's order rather than the input's (spec §8.10.3).
    ScanSensorOrder,
    /// The records layout's lean models: common cases first, low bits in bulk (spec §8.12.1).
    RecordsLean,
    /// A `CTXP` section: the direct voxels' contexts start from a trained table (spec §8.3.8).
    ContextPriors,
    /// A `dens` section in a scan-order file: its points stand for runs of consecutive duplicates,
    /// each decoding to its range bin's count (spec §10.3).
    ScanDensity,
}

/// Every feature with the minor version that brought it, oldest first. Format 1.1 (the first
/// release) is everything else: grid partition, direct and learned voxels, intensity, LAS metadata.
pub const FEATURES: [(Feature, u16); 19] = [
    (Feature::Refinement, 2),
    (Feature::DensityTable, 3),
    (Feature::IntensityByCell, 4),
    (Feature::Classification, 5),
    (Feature::Returns, 5),
    (Feature::Flags, 5),
    (Feature::Colour, 6),
    (Feature::ScanOrder, 7),
    (Feature::LasFields, 8),
    (Feature::ScanLayouts, 9),
    (Feature::ScanCells, 10),
    (Feature::LasOrder, 11),
    (Feature::ScanShots, 12),
    (Feature::ScanRefinement, 13),
    (Feature::Records, 14),
    (Feature::ScanSensorOrder, 15),
    (Feature::RecordsLean, 16),
    (Feature::ContextPriors, 17),
    (Feature::ScanDensity, 18),
];

/// The oldest minor version a writer stamps (1.0 was a pre-release).
pub const OLDEST_MINOR: u16 = 1;
/// The newest minor version this build reads and writes.
pub const NEWEST_MINOR: u16 = VERSION_MINOR;
const _: () = assert!(FEATURES[FEATURES.len() - 1].1 == NEWEST_MINOR, "the newest version brings a feature");

impl Feature {
    /// The minor version that brought it.
    pub fn since(self) -> u16 {
        FEATURES.iter().find(|(f, _)| *f == self).map_or(NEWEST_MINOR, |&(_, v)| v)
    }

    fn bit(self) -> u64 {
        1 << self as u64
    }
}

/// A set of [`Feature`]s (one bit each: room for 64).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FeatureSet(u64);

impl FeatureSet {
    /// Every feature of the newest version.
    pub fn all() -> FeatureSet {
        FEATURES.iter().fold(FeatureSet::default(), |s, &(f, _)| s.with(f))
    }

    pub fn with(self, f: Feature) -> FeatureSet {
        FeatureSet(self.0 | f.bit())
    }

    /// `self` with `f` when `on`.
    pub fn with_if(self, f: Feature, on: bool) -> FeatureSet {
        if on {
            self.with(f)
        } else {
            self
        }
    }

    pub fn contains(self, f: Feature) -> bool {
        self.0 & f.bit() != 0
    }

    /// The oldest minor version that has all of them.
    pub fn oldest_minor(self) -> u16 {
        FEATURES.iter().filter(|(f, _)| self.contains(*f)).map(|&(_, v)| v).fold(OLDEST_MINOR, u16::max)
    }
}

/// The features a file of minor version `max_minor` or older may use: what `pct-enc --max-version
/// 1.N` allows. Below [`OLDEST_MINOR`]: none; above [`NEWEST_MINOR`]: all.
pub fn features_allowed(max_minor: u16) -> FeatureSet {
    FEATURES.iter().filter(|(_, v)| *v <= max_minor).fold(FeatureSet::default(), |s, &(f, _)| s.with(f))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_version_allows_what_came_with_it_and_before() {
        assert_eq!(features_allowed(1), FeatureSet::default());
        assert_eq!(features_allowed(NEWEST_MINOR), FeatureSet::all());
        for minor in OLDEST_MINOR..=NEWEST_MINOR {
            let allowed = features_allowed(minor);
            assert!(allowed.oldest_minor() <= minor);
            for (f, since) in FEATURES {
                assert_eq!(allowed.contains(f), since <= minor, "{f:?} in 1.{minor}");
                assert_eq!(FeatureSet::default().with(f).oldest_minor(), since);
            }
        }
        let las = FeatureSet::default().with(Feature::Refinement).with(Feature::Flags);
        assert_eq!(las.oldest_minor(), 5);
    }
}
