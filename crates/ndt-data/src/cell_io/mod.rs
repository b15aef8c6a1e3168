//! NDT cell files: the official NDT-Transformer format and our own `.ndt` format.
//!
//! **Official** (`cloud_<row>_ndt.bin`, oxford.md section 5): raw little-endian float64, no header,
//! `[N, 12]` rows `[mu_x, mu_y, mu_z, C row-major (9)]`, N = 2000 normally. The covariance is
//! stored as estimated: the official loader's `x 1000` is a network-input scaling and is NOT
//! applied here. The point counts are not in the file: [`read_official_cells`] returns
//! `n_points = 0` ("unknown") for every cell.
//!
//! **Own format** (`.ndt`, [`CellFile`]): the same rows plus the point count of every cell, the
//! sampler parameters, the source cloud and the voxel size. Layout (all little-endian):
//!
//! | offset | bytes | content |
//! |---|---|---|
//! | 0 | 8 | magic `b"NDTCELLS"` |
//! | 8 | 4 | format version, `u32` = 1 |
//! | 12 | 4 | `H`, length of the JSON header, `u32`; `16 + H` is a multiple of 8 (space padded) |
//! | 16 | H | UTF-8 JSON: `{"n_cells", "sampler", "source", "voxel_size_m"}` (nulls where unknown) |
//! | 16 + H | 96 N | cells `[N, 12]` float64, rows as in the official format |
//! | 16 + H + 96 N | 4 N | point counts `[N]` `u32` |
//! | end - 8 | 8 | FNV-1a 64 checksum of every byte before it, `u64` |
//!
//! The cell block is 8-byte aligned, so `numpy.frombuffer(b, '<f8', 12 * N, 16 + H)` reads it.
//! Readers reject an empty or truncated file, a wrong magic or version, a bad header, a checksum
//! mismatch and any non-finite value, naming the file; writers refuse non-finite cells and write
//! atomically.
//!
//! **Cells for the network.** The two readers check the format only (any finite rows round-trip).
//! [`read_cells_checked`], the reader of every path that feeds cells to the network (`ndt
//! describe`, `ndt recall` / eval over a prepared benchmark, training, the pipeline), also
//! checks every covariance with [`ndt_core::check_covariance`]: symmetric within 1e-6 of its
//! largest entry, smallest eigenvalue at least -1e-6 of the largest, else
//! [`DataError::BadCovariance`] naming the file, the cell and the defect. A zero covariance
//! passes (a cell of identical points; the official files may hold such cells).

mod ndt_format;
mod official;

pub use ndt_format::{
    CELL_FILE_MAGIC, CELL_FILE_VERSION, read_cell_file, write_cell_file, write_cell_file_in,
};
pub use official::{
    OFFICIAL_ROW_BYTES, read_official_cells, write_official_cells, write_official_cells_in,
};

use std::path::Path;

use ndt_core::NdtCell;
use ndt_sample::{Sampled, SamplerConfig};

use crate::DataError;

/// The content of an own-format `.ndt` cell file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CellFile {
    /// The cells, with their point counts, in the order the sampler produced them.
    pub cells: Vec<NdtCell>,
    /// The sampler parameters that made them, if known.
    pub sampler: Option<SamplerConfig>,
    /// Where they came from (e.g. the source cloud's path), if known.
    pub source: Option<String>,
    /// The voxel size of the sampler's seed grid (step 1), in cloud units, if known.
    pub voxel_size_m: Option<f64>,
}

impl CellFile {
    /// Cells only, nothing else known.
    pub fn from_cells(cells: Vec<NdtCell>) -> Self {
        Self {
            cells,
            ..Self::default()
        }
    }

    /// The output of [`ndt_sample::sample_cells`] with the config that made it and its source.
    pub fn from_sampled(sampled: Sampled, sampler: &SamplerConfig, source: Option<String>) -> Self {
        Self {
            cells: sampled.cells,
            sampler: Some(sampler.clone()),
            source,
            voxel_size_m: Some(sampled.voxel_size_m),
        }
    }
}

/// Reads a cell file by its name (`.ndt`: own format, anything else: official `[N, 12]`) and
/// checks every covariance ([`check_cells`]): the reader for cells that go to the network.
pub fn read_cells_checked(path: &Path) -> Result<Vec<NdtCell>, DataError> {
    let cells = if path.extension().is_some_and(|e| e == "ndt") {
        read_cell_file(path)?.cells
    } else {
        read_official_cells(path)?
    };
    check_cells(path, &cells)?;
    Ok(cells)
}

/// An error naming `path`, the first bad cell and its defect unless every covariance passes
/// [`ndt_core::check_covariance`].
pub fn check_cells(path: &Path, cells: &[NdtCell]) -> Result<(), DataError> {
    for (index, cell) in cells.iter().enumerate() {
        ndt_core::check_covariance(&cell.cov).map_err(|defect| DataError::BadCovariance {
            path: path.to_path_buf(),
            index,
            defect,
        })?;
    }
    Ok(())
}

/// The index of the first cell with a non-finite mean or covariance.
fn first_non_finite(cells: &[NdtCell]) -> Option<usize> {
    cells
        .iter()
        .position(|c| !c.to_row12().iter().all(|v| v.is_finite()))
}
