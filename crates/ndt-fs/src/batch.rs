//! [`SyncBatch`]: atomic writes of many files with a single sync pass at the end.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::FsError;
use crate::atomic::{dir_of, sync_dir, write_via_temp};

/// Threads that issue the file syncs of [`SyncBatch::finish`].
pub const SYNC_THREADS: usize = 16;

/// Atomic writes of many files with one sync at the end, for batch conversions: each file is
/// written completely to its temporary name and then renamed (as [`crate::write_with`] does, so
/// a killed process never leaves a half-written file under a final name), but without an
/// `fsync` per file; [`SyncBatch::finish`] then syncs every file written and each of their
/// directories once. Durable against power loss only once `finish` has returned `Ok`: write a
/// batch's "done" marker (a manifest) after it, with [`crate::write`].
///
/// Shareable between threads (`&SyncBatch` is `Sync`).
///
/// ```
/// # fn main() -> Result<(), ndt_fs::FsError> {
/// let dir = std::env::temp_dir().join(format!("ndt-sync-batch-doc-{}", std::process::id()));
/// let batch = ndt_fs::SyncBatch::new();
/// batch.write(&dir.join("a.bin"), b"first")?;
/// batch.write(&dir.join("b.bin"), b"second")?;
/// assert_eq!(batch.finish()?, 2);
/// # std::fs::remove_dir_all(&dir).ok();
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Default)]
pub struct SyncBatch {
    written: std::sync::Mutex<Vec<PathBuf>>,
    /// Sync each file as it is written instead of once in `finish` (for comparisons).
    per_file: bool,
}

impl SyncBatch {
    /// An empty batch.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty batch that syncs every file as it is written (as [`crate::write_with`] does)
    /// and only the directories in [`Self::finish`]: the per-file baseline the batch sync is
    /// measured against.
    pub fn per_file() -> Self {
        Self {
            per_file: true,
            ..Self::default()
        }
    }

    /// Writes `path` with the bytes `write` produces: temporary file, all bytes written and
    /// flushed to the OS, rename; no `fsync` (see [`Self::finish`]). On any error the temporary
    /// file is removed and the destination is left untouched.
    pub fn write_with(
        &self,
        path: &Path,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<(), FsError> {
        write_via_temp(path, write, self.per_file)?;
        self.written
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(path.to_path_buf());
        Ok(())
    }

    /// Writes `bytes` to `path` (see [`Self::write_with`]).
    pub fn write(&self, path: &Path, bytes: &[u8]) -> Result<(), FsError> {
        self.write_with(path, |w| w.write_all(bytes))
    }

    /// Files written so far.
    pub fn len(&self) -> usize {
        self.written.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// Whether no file was written.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Syncs every file written (data and metadata) and then each distinct directory holding
    /// them (the renames), once; returns the number of files. The file syncs are issued from
    /// [`SYNC_THREADS`] threads at once (they wait on the device, not the CPU, and the
    /// filesystem can commit concurrent syncs together). The first failure is returned, naming
    /// its path.
    pub fn finish(self) -> Result<usize, FsError> {
        let written = self.written.into_inner().unwrap_or_else(|e| e.into_inner());
        if !self.per_file {
            sync_files(&written)?;
        }
        let mut dirs: Vec<&Path> = written.iter().map(|p| dir_of(p)).collect();
        dirs.sort();
        dirs.dedup();
        for dir in dirs {
            sync_dir(dir)?;
        }
        Ok(written.len())
    }
}

/// `fsync` of every file of `paths`, from up to [`SYNC_THREADS`] threads.
fn sync_files(paths: &[PathBuf]) -> Result<(), FsError> {
    let per_thread = paths.len().div_ceil(SYNC_THREADS).max(1);
    std::thread::scope(|scope| {
        let workers: Vec<_> = paths
            .chunks(per_thread)
            .map(|paths| {
                scope.spawn(move || {
                    paths.iter().try_for_each(|path| {
                        std::fs::File::open(path)
                            .and_then(|f| f.sync_all())
                            .map_err(FsError::on(path))
                    })
                })
            })
            .collect();
        workers.into_iter().try_for_each(|w| {
            w.join().unwrap_or_else(|_| {
                Err(FsError::new(
                    "<sync thread>",
                    std::io::Error::other("a sync thread panicked"),
                ))
            })
        })
    })
}
