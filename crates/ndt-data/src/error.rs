//! The one error type of `ndt-data`. Every variant names the file (and line where there is one).

use std::path::PathBuf;

/// Errors of `ndt-data`.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// An IO error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file whose content is not what its format requires.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}
