//! (being written)
use super::FormatError;
use crate::cloud::PointCloud;
use crate::limits::Budget;
use std::io::Write;

pub fn read(_bytes: &[u8], _budget: &Budget) -> Result<PointCloud, FormatError> {
    Err(FormatError::Unsupported { format: "pcd", what: "reader not written yet".into() })
}
pub fn write<W: Write>(_cloud: &PointCloud, _out: W) -> Result<(), FormatError> {
    Err(FormatError::Unsupported { format: "pcd", what: "writer not written yet".into() })
}
