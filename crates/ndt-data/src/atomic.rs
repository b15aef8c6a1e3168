//! Atomic file writes of this crate's writers: `ndt-fs` (the one implementation of the
//! workspace) with [`DataError`] results.

use std::io::Write;
use std::path::Path;

use crate::DataError;

/// Writes a file atomically with the bytes `write` produces ([`ndt_fs::write_with`]).
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), DataError> {
    Ok(ndt_fs::write_with(path, write)?)
}

/// Writes `bytes` to `path` atomically ([`ndt_fs::write`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    Ok(ndt_fs::write(path, bytes)?)
}
