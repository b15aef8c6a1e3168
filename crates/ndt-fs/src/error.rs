//! The one error type of `ndt-fs`: the path and the IO error.

use std::path::{Path, PathBuf};

/// An IO error while writing `path` (the target, or the directory being created or synced).
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct FsError {
    /// The file or directory concerned.
    pub path: PathBuf,
    /// The underlying error.
    pub source: std::io::Error,
}

impl FsError {
    /// An error on `path`.
    pub fn new(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self {
            path: path.into(),
            source,
        }
    }

    /// A closure mapping an IO error on `path` to an [`FsError`] (for `map_err`).
    pub(crate) fn on(path: &Path) -> impl FnOnce(std::io::Error) -> FsError + '_ {
        move |source| FsError::new(path, source)
    }
}

impl From<FsError> for std::io::Error {
    /// The IO error with the path prepended to its message (its kind kept).
    fn from(e: FsError) -> Self {
        std::io::Error::new(e.source.kind(), e.to_string())
    }
}
