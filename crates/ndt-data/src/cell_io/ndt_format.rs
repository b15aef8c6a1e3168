//! Our own `.ndt` cell file (layout in the [parent module docs](super)): magic, version, a JSON
//! header with the sampler parameters, the official rows, the point counts and a checksum.

use std::path::Path;

use ndt_core::NdtCell;
use ndt_sample::SamplerConfig;

use super::official::{OFFICIAL_ROW_BYTES, push_row, row_from_le};
use super::{CellFile, first_non_finite};
use crate::DataError;
use crate::atomic::write_atomic;
use ndt_fs::SyncBatch;

/// The first 8 bytes of an own-format cell file.
pub const CELL_FILE_MAGIC: [u8; 8] = *b"NDTCELLS";
/// The format version this crate writes and reads.
pub const CELL_FILE_VERSION: u32 = 1;

/// Fixed prefix: magic, version, header length.
const PREFIX_BYTES: usize = 16;
const CHECKSUM_BYTES: usize = 8;

/// The JSON header.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    n_cells: usize,
    sampler: Option<SamplerConfig>,
    source: Option<String>,
    voxel_size_m: Option<f64>,
}

/// FNV-1a, 64 bit.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Writes an own-format cell file atomically. Refuses a cell with a non-finite value.
pub fn write_cell_file(path: &Path, file: &CellFile) -> Result<(), DataError> {
    write_atomic(path, &cell_file_bytes(path, file)?)
}

/// [`write_cell_file`] as part of a batch: atomic, synced by [`SyncBatch::finish`].
pub fn write_cell_file_in(
    batch: &SyncBatch,
    path: &Path,
    file: &CellFile,
) -> Result<(), DataError> {
    Ok(batch.write(path, &cell_file_bytes(path, file)?)?)
}

/// The bytes of an own-format cell file (`path` names the file in errors).
fn cell_file_bytes(path: &Path, file: &CellFile) -> Result<Vec<u8>, DataError> {
    let format_err = |message: String| DataError::Format {
        path: path.to_path_buf(),
        message,
    };
    if let Some(index) = first_non_finite(&file.cells) {
        return Err(DataError::NonFiniteCell {
            path: path.to_path_buf(),
            index,
        });
    }
    if file.voxel_size_m.is_some_and(|v| !v.is_finite()) {
        return Err(format_err("voxel_size_m is not finite".into()));
    }
    let header = Header {
        n_cells: file.cells.len(),
        sampler: file.sampler.clone(),
        source: file.source.clone(),
        voxel_size_m: file.voxel_size_m,
    };
    let mut json = serde_json::to_vec(&header).map_err(|e| format_err(format!("header: {e}")))?;
    while !(PREFIX_BYTES + json.len()).is_multiple_of(8) {
        json.push(b' ');
    }
    let header_len = u32::try_from(json.len()).map_err(|_| format_err("header too long".into()))?;
    let n = file.cells.len();
    let mut bytes = Vec::with_capacity(PREFIX_BYTES + json.len() + n * 100 + CHECKSUM_BYTES);
    bytes.extend_from_slice(&CELL_FILE_MAGIC);
    bytes.extend_from_slice(&CELL_FILE_VERSION.to_le_bytes());
    bytes.extend_from_slice(&header_len.to_le_bytes());
    bytes.extend_from_slice(&json);
    for cell in &file.cells {
        push_row(&mut bytes, cell);
    }
    for cell in &file.cells {
        bytes.extend_from_slice(&cell.n_points.to_le_bytes());
    }
    let checksum = fnv1a64(&bytes);
    bytes.extend_from_slice(&checksum.to_le_bytes());
    Ok(bytes)
}

fn u32_at(bytes: &[u8], offset: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[offset..offset + 4]);
    u32::from_le_bytes(b)
}

/// Reads an own-format cell file, checking magic, version, header, length, checksum and that
/// every value is finite.
pub fn read_cell_file(path: &Path) -> Result<CellFile, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format_err = |message: String| DataError::Format {
        path: path.to_path_buf(),
        message,
    };
    let truncated = |message: String| DataError::Truncated {
        path: path.to_path_buf(),
        message,
    };
    if bytes.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
            what: "0 bytes".into(),
        });
    }
    if bytes.len() < PREFIX_BYTES {
        return Err(truncated(format!(
            "{} bytes, shorter than the 16-byte prefix",
            bytes.len()
        )));
    }
    if bytes[..8] != CELL_FILE_MAGIC {
        return Err(format_err(format!(
            "not an ndt cell file (magic {:?}, expected \"NDTCELLS\"; an official N x 12 file is \
             read with --format official)",
            String::from_utf8_lossy(&bytes[..8])
        )));
    }
    let version = u32_at(&bytes, 8);
    if version != CELL_FILE_VERSION {
        return Err(format_err(format!(
            "cell file version {version}, this build reads version {CELL_FILE_VERSION}"
        )));
    }
    let header_len = u32_at(&bytes, 12) as usize;
    let data_start = PREFIX_BYTES + header_len;
    if bytes.len() < data_start + CHECKSUM_BYTES {
        return Err(truncated(format!(
            "{} bytes, the header alone needs {}",
            bytes.len(),
            data_start + CHECKSUM_BYTES
        )));
    }
    let header: Header = serde_json::from_slice(&bytes[PREFIX_BYTES..data_start])
        .map_err(|e| format_err(format!("header JSON: {e}")))?;
    let n = header.n_cells;
    let expected = n
        .checked_mul(OFFICIAL_ROW_BYTES + 4)
        .and_then(|v| v.checked_add(data_start + CHECKSUM_BYTES))
        .ok_or_else(|| format_err(format!("n_cells {n} is too large")))?;
    if bytes.len() < expected {
        return Err(truncated(format!(
            "{n} cells need {expected} bytes, found {}",
            bytes.len()
        )));
    }
    if bytes.len() > expected {
        return Err(format_err(format!(
            "{} bytes after the {expected} that {n} cells need",
            bytes.len() - expected
        )));
    }
    let body = expected - CHECKSUM_BYTES;
    let mut stored = [0u8; 8];
    stored.copy_from_slice(&bytes[body..]);
    if u64::from_le_bytes(stored) != fnv1a64(&bytes[..body]) {
        return Err(format_err(
            "checksum mismatch: the file is corrupted".into(),
        ));
    }
    let counts_start = data_start + n * OFFICIAL_ROW_BYTES;
    let cells: Vec<NdtCell> = bytes[data_start..counts_start]
        .chunks_exact(OFFICIAL_ROW_BYTES)
        .zip(bytes[counts_start..body].chunks_exact(4))
        .map(|(row, count)| NdtCell {
            n_points: u32_at(count, 0),
            ..row_from_le(row)
        })
        .collect();
    if let Some(index) = first_non_finite(&cells) {
        return Err(DataError::NonFiniteCell {
            path: path.to_path_buf(),
            index,
        });
    }
    if header.voxel_size_m.is_some_and(|v| !v.is_finite()) {
        return Err(format_err("voxel_size_m is not finite".into()));
    }
    Ok(CellFile {
        cells,
        sampler: header.sampler,
        source: header.source,
        voxel_size_m: header.voxel_size_m,
    })
}
