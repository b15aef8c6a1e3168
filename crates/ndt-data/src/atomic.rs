//! Atomic file writes: write to a temporary file in the destination's directory, flush, then
//! rename over the destination, so a reader or a crash never sees a half-written file.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::DataError;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The temporary path used while `path` is being written (same directory, hidden, unique per
/// process and thread so parallel writers never collide).
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tid = format!("{:?}", std::thread::current().id());
    let tid: String = tid.chars().filter(|c| c.is_ascii_digit()).collect();
    path.with_file_name(format!(".{name}.tmp-{}-{tid}", std::process::id()))
}

/// Writes a file atomically with the bytes `write` produces. On any error the temporary file is
/// removed and the destination is left untouched.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), DataError> {
    write_via_temp(path, write, true)
}

/// Writes `path` through a temporary file beside it: every byte written (and with `sync` the
/// data on disk) before the rename makes it visible. On any error the temporary file is removed
/// and the destination is left untouched.
fn write_via_temp(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    sync: bool,
) -> Result<(), DataError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let tmp = temp_path(path);
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut buf = std::io::BufWriter::new(file);
        write(&mut buf)?;
        let file = buf.into_inner().map_err(|e| e.into_error())?;
        if sync {
            file.sync_all()?;
        }
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if let Err(source) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(DataError::Io {
            path: path.to_path_buf(),
            source,
        });
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Threads that issue the file syncs of [`SyncBatch::finish`].
pub const SYNC_THREADS: usize = 16;

/// Atomic writes of many files with one sync at the end, for batch conversions: each file is
/// written completely to its temporary name and then renamed (as [`write_atomic_with`] does, so
/// a killed process never leaves a half-written file under a final name), but without an
/// `fsync` per file; [`SyncBatch::finish`] then syncs every file written and each of their
/// directories once. Durable against power loss only once `finish` has returned `Ok`.
///
/// Shareable between threads (`&SyncBatch` is `Sync`).
///
/// ```
/// # fn main() -> Result<(), ndt_data::DataError> {
/// let dir = std::env::temp_dir().join(format!("ndt-sync-batch-doc-{}", std::process::id()));
/// let batch = ndt_data::atomic::SyncBatch::new();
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
}

impl SyncBatch {
    /// An empty batch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes `path` with the bytes `write` produces: temporary file, all bytes written and
    /// flushed to the OS, rename; no `fsync` (see [`Self::finish`]). On any error the temporary
    /// file is removed and the destination is left untouched.
    pub fn write_with(
        &self,
        path: &Path,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<(), DataError> {
        write_via_temp(path, write, false)?;
        self.written
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(path.to_path_buf());
        Ok(())
    }

    /// Writes `bytes` to `path` (see [`Self::write_with`]).
    pub fn write(&self, path: &Path, bytes: &[u8]) -> Result<(), DataError> {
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
    pub fn finish(self) -> Result<usize, DataError> {
        let written = self.written.into_inner().unwrap_or_else(|e| e.into_inner());
        let per_thread = written.len().div_ceil(SYNC_THREADS).max(1);
        std::thread::scope(|scope| {
            let workers: Vec<_> = written
                .chunks(per_thread)
                .map(|paths| {
                    scope.spawn(move || {
                        for path in paths {
                            std::fs::File::open(path)
                                .and_then(|f| f.sync_all())
                                .map_err(io_err(path))?;
                        }
                        Ok::<(), DataError>(())
                    })
                })
                .collect();
            workers.into_iter().try_for_each(|w| {
                w.join().unwrap_or_else(|_| {
                    Err(DataError::Io {
                        path: PathBuf::from("<sync thread>"),
                        source: std::io::Error::other("a sync thread panicked"),
                    })
                })
            })
        })?;
        let mut dirs: Vec<&Path> = written
            .iter()
            .map(|p| match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d,
                _ => Path::new("."),
            })
            .collect();
        dirs.sort();
        dirs.dedup();
        for dir in dirs {
            sync_dir(dir)?;
        }
        Ok(written.len())
    }
}

/// `fsync` of a directory (makes the renames into it durable); a no-op where directories
/// cannot be opened as files (Windows).
fn sync_dir(dir: &Path) -> Result<(), DataError> {
    #[cfg(unix)]
    {
        std::fs::File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io_err(dir))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_replaces_without_leftovers() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(io_err(Path::new("tempdir")))?;
        let path = dir.path().join("sub").join("a.bin");
        write_atomic(&path, b"first")?;
        write_atomic(&path, b"second")?;
        assert_eq!(std::fs::read(&path).map_err(io_err(&path))?, b"second");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap_or(dir.path()))
            .map_err(io_err(dir.path()))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "temporary files left behind: {names:?}");
        Ok(())
    }

    #[test]
    fn batch_writes_rename_complete_files_and_sync_once() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(io_err(Path::new("tempdir")))?;
        let batch = SyncBatch::new();
        assert!(batch.is_empty());
        let (a, b) = (
            dir.path().join("a.bin"),
            dir.path().join("sub").join("b.bin"),
        );
        batch.write(&a, b"first")?;
        batch.write(&a, b"again")?;
        batch.write(&b, b"second")?;
        // A failing write leaves its destination untouched and no temporary file.
        let err = batch.write_with(&b, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(err.is_err());
        // Visible under the final names before the sync, complete.
        assert_eq!(std::fs::read(&a).map_err(io_err(&a))?, b"again");
        assert_eq!(std::fs::read(&b).map_err(io_err(&b))?, b"second");
        assert_eq!(batch.len(), 3);
        assert_eq!(batch.finish()?, 3);
        for d in [dir.path().to_path_buf(), dir.path().join("sub")] {
            let names: Vec<_> = std::fs::read_dir(&d)
                .map_err(io_err(&d))?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with('.'))
                .collect();
            assert!(names.is_empty(), "temporary files left behind: {names:?}");
        }
        Ok(())
    }

    #[test]
    fn failed_write_leaves_destination_untouched() -> Result<(), DataError> {
        let dir = tempfile::tempdir().map_err(io_err(Path::new("tempdir")))?;
        let path = dir.path().join("a.bin");
        write_atomic(&path, b"good")?;
        let err = write_atomic_with(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).map_err(io_err(&path))?, b"good");
        assert_eq!(
            std::fs::read_dir(dir.path())
                .map_err(io_err(dir.path()))?
                .count(),
            1
        );
        Ok(())
    }
}
