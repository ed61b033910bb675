//! What the coder of one chunk keeps: its contexts, reset at every chunk.

use super::attribute_coder::{ColourModels, IntensityModels, SymbolModels, Window};
use super::{direct, learned};
use crate::entropy::UIntModel;

/// Contexts of one chunk (spec §8): reset at every chunk so chunks decode independently.
#[derive(Default, Clone)]
pub(super) struct ChunkModels {
    /// Voxel key deltas (spec §8.1).
    pub(super) key_delta: UIntModel,
    /// Voxel modes (spec §8.2).
    pub(super) mode: UIntModel,
    /// The direct mode's contexts and the cells coded so far (spec §8.3).
    pub(super) direct: direct::Models,
    /// Intensity deltas (spec §8.4).
    pub(super) intensity: IntensityModels,
    /// Classes (spec §8.6).
    pub(super) class: SymbolModels,
    /// Returns (spec §8.7).
    pub(super) returns: SymbolModels,
    /// Classification flags (spec §8.8).
    pub(super) flags: SymbolModels,
    /// Colours (spec §8.9).
    pub(super) colour: ColourModels,
    /// The chunk's last direct points, which predict a starting point's attributes (§8.4, §8.6, §8.7).
    pub(super) window: Window,
    /// The learned mode's contexts (spec §8.5), when the file has a model.
    pub(super) learned: Option<learned::Models>,
}
