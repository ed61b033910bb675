//! PCT: a point-cloud codec for LiDAR sweeps and HD-map tiles.
//!
//! Layers, each with its own error type (see `doc/STRUCTURE.md`):
//! - [`formats`]: KITTI / PLY / PCD / LAS / LAZ readers and writers ([`formats::FormatError`]).
//! - [`container`]: the byte-exact `.pct` container of the spec (`spec/README.md`), and which version
//!   brought which feature ([`container::version`]) ([`container::ContainerError`]).
//! - [`entropy`]: the adaptive binary range coder used by the voxel payloads, and the [`entropy::Coder`]
//!   walk that encodes, decodes and estimates rates with one model.
//! - [`codec`]: encode a [`PointCloud`] to `.pct` bytes and back: grid, voxel modes, attributes,
//!   refinement, scan order.
//! - [`metrics`]: D1 PSNR, Chamfer and Hausdorff distances for evaluation.
//! - [`learned`]: the learned voxel transform's model file format and lean f32 inference (no burn).
//! - [`output`]: atomic output files (a complete file or none), for the tools and the bindings.
//!
//! The command-line tools (`src/bin`, feature `cli`) add argument parsing and messages on top;
//! `cargo build --lib --no-default-features` builds this library without their dependencies.
//!
//! None of these depend on the neural-network stack, so the parser builds and fuzzes in seconds.

pub mod cloud;
pub mod codec;
pub mod container;
pub mod entropy;
pub mod formats;
pub mod las_fields;
pub mod learned;
pub mod limits;
pub mod metrics;
pub mod output;
pub mod symbol_coder;

pub use cloud::{LasMetadata, LasVlr, PointCloud};
pub use las_fields::LasFields;
pub use limits::{Budget, LimitExceeded, Limits};
