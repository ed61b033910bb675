//! Training side of PCT's learned voxel transform (burn 0.22, flex CPU backend).
//!
//! - [`model`]: the burn model, tensor for tensor the architecture that `pct::learned` evaluates
//!   without burn, plus the point-weighted symmetric Chamfer loss.
//! - [`data`]: KITTI sweeps cut into the pieces the codec codes, with their kNN graphs.
//! - [`eval`]: whole-sweep and per-piece metrics of a model file through the lean path.
//! - [`train`]: the `pct-train` loop (Adam, seeded batches and augmentation, validation,
//!   checkpoints and resume).

pub mod data;
pub mod eval;
pub mod model;
pub mod paper;
pub mod train;
