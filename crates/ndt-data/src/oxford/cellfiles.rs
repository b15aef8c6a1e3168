//! The cell files of a prepared benchmark, through [`crate::cell_io`]: sampled cells in the own
//! `.ndt` format (with point counts and the sampler config), official files read as they are.

use std::path::Path;

use ndt_core::NdtCell;
use ndt_sample::{Sampled, SamplerConfig};

use crate::DataError;
use crate::cell_io::{CellFile, OFFICIAL_ROW_BYTES, read_cells_checked, write_cell_file};

/// Writes sampled cells atomically in the own `.ndt` format.
pub(crate) fn write_sampled(
    path: &Path,
    sampled: Sampled,
    sampler: &SamplerConfig,
    source: &str,
) -> Result<(), DataError> {
    write_cell_file(
        path,
        &CellFile::from_sampled(sampled, sampler, Some(source.to_string())),
    )
}

/// Reads a cell file: `.ndt` in the own format, anything else as an official `[N, 12]` file;
/// every covariance checked ([`read_cells_checked`]).
pub(crate) fn read_cells(path: &Path) -> Result<Vec<NdtCell>, DataError> {
    read_cells_checked(path)
}

/// The number of cells of an official `[N, 12]` file from its size, or an error if the size is
/// zero or not a whole number of rows.
pub(crate) fn count_official_cells(path: &Path) -> Result<usize, DataError> {
    let len = std::fs::metadata(path)
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .len();
    let row = OFFICIAL_ROW_BYTES as u64;
    if len == 0 || !len.is_multiple_of(row) {
        return Err(DataError::Truncated {
            path: path.to_path_buf(),
            message: format!("{len} bytes is not a whole, non-zero number of {row}-byte cells"),
        });
    }
    Ok((len / row) as usize)
}
