//! The one error type of `ndt-eval`. Variants name the file or the run pair and the problem.

use std::path::PathBuf;

/// Errors of `ndt-eval`.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Descriptor loading or search failed (names the file).
    #[error(transparent)]
    Index(#[from] ndt_index::IndexError),
    /// Reading or writing a file failed (names the file).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Sets and descriptors that do not fit together (run counts, row counts, dimensions).
    #[error("{0}")]
    Mismatch(String),
    /// A results JSON that cannot be read or written.
    #[error("{path}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Drawing a plot failed.
    #[error("{path}: cannot draw the plot: {message}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

impl From<ndt_fs::FsError> for EvalError {
    fn from(e: ndt_fs::FsError) -> Self {
        EvalError::Io {
            path: e.path,
            source: e.source,
        }
    }
}
