//! Atomic file writes, from `ndt-fs` (the one implementation of the workspace), with
//! [`DataError`] results for this crate's writers. [`SyncBatch`] and [`SYNC_THREADS`] are
//! `ndt_fs`'s, re-exported so `ndt_data::atomic::SyncBatch` keeps resolving.

use std::io::Write;
use std::path::Path;

pub use ndt_fs::{SYNC_THREADS, SyncBatch};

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
