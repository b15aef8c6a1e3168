//! The official NDT-Transformer cell file: raw little-endian float64 `[N, 12]`, no header.

use std::path::Path;

use ndt_core::NdtCell;

use super::first_non_finite;
use crate::DataError;
use crate::atomic::write_atomic;
use ndt_fs::SyncBatch;

/// Bytes per row of the official format (12 x f64).
pub const OFFICIAL_ROW_BYTES: usize = 96;

/// Reads an official cell file. The file holds no point counts: every cell has `n_points = 0`
/// (unknown). The covariance is returned as stored (not scaled).
pub fn read_official_cells(path: &Path) -> Result<Vec<NdtCell>, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if bytes.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
            what: "0 bytes".into(),
        });
    }
    if !bytes.len().is_multiple_of(OFFICIAL_ROW_BYTES) {
        return Err(DataError::Truncated {
            path: path.to_path_buf(),
            message: format!(
                "{} bytes is not a multiple of {OFFICIAL_ROW_BYTES} (12 float64 per cell)",
                bytes.len()
            ),
        });
    }
    let cells: Vec<NdtCell> = bytes
        .chunks_exact(OFFICIAL_ROW_BYTES)
        .map(row_from_le)
        .collect();
    if let Some(index) = first_non_finite(&cells) {
        return Err(DataError::NonFiniteCell {
            path: path.to_path_buf(),
            index,
        });
    }
    Ok(cells)
}

/// Writes cells in the official format, atomically (point counts are dropped). Refuses a cell
/// with a non-finite value.
pub fn write_official_cells(path: &Path, cells: &[NdtCell]) -> Result<(), DataError> {
    write_atomic(path, &official_bytes(path, cells)?)
}

/// [`write_official_cells`] as part of a batch: atomic, synced by [`SyncBatch::finish`].
pub fn write_official_cells_in(
    batch: &SyncBatch,
    path: &Path,
    cells: &[NdtCell],
) -> Result<(), DataError> {
    Ok(batch.write(path, &official_bytes(path, cells)?)?)
}

/// The bytes of an official cell file (`path` names the file in errors).
fn official_bytes(path: &Path, cells: &[NdtCell]) -> Result<Vec<u8>, DataError> {
    if let Some(index) = first_non_finite(cells) {
        return Err(DataError::NonFiniteCell {
            path: path.to_path_buf(),
            index,
        });
    }
    let mut bytes = Vec::with_capacity(cells.len() * OFFICIAL_ROW_BYTES);
    for cell in cells {
        push_row(&mut bytes, cell);
    }
    Ok(bytes)
}

/// Appends the 12 little-endian f64 of a cell's row.
pub(super) fn push_row(bytes: &mut Vec<u8>, cell: &NdtCell) {
    for v in cell.to_row12() {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
}

/// A cell from 96 little-endian bytes, `n_points = 0`.
pub(super) fn row_from_le(row: &[u8]) -> NdtCell {
    let mut values = [0.0; 12];
    for (v, b) in values.iter_mut().zip(row.chunks_exact(8)) {
        let mut le = [0u8; 8];
        le.copy_from_slice(b);
        *v = f64::from_le_bytes(le);
    }
    NdtCell::from_row12(&values, 0)
}
