//! Dataset inspection.
use std::path::Path;

use super::DatasetError;

/// Summary of a dataset folder.
#[derive(Debug, Clone)]
pub struct InspectReport {}

/// Reads a dataset folder.
pub fn inspect(_dir: impl AsRef<Path>) -> Result<InspectReport, DatasetError> {
    Ok(InspectReport {})
}
