//! (being written)
use super::FormatError;
use crate::cloud::PointCloud;
use crate::limits::Budget;
use std::io::{Seek, Write};

pub fn read(_bytes: &[u8], _budget: &Budget) -> Result<PointCloud, FormatError> {
    Err(FormatError::Unsupported { format: "las", what: "reader not written yet".into() })
}
pub fn write<W: Write + Seek + Send + Sync + 'static>(_cloud: &PointCloud, _laz: bool, _out: W) -> Result<(), FormatError> {
    Err(FormatError::Unsupported { format: "las", what: "writer not written yet".into() })
}
