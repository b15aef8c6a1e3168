//! The one error type of `ndt-places`: set files that cannot be read or written, naming the file.

use std::path::PathBuf;

/// Errors of `ndt-places` (reading and writing the set files).
#[derive(Debug, thiserror::Error)]
pub enum PlacesError {
    /// An IO error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A bad line of a CSV table ([`crate::CsvTable`]): the message names the column.
    #[error("{path}:{line}: {message}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line (the header is line 1 when it is the first line).
        line: usize,
        /// What is wrong, naming the column where there is one.
        message: String,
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

impl From<ndt_fs::FsError> for PlacesError {
    fn from(e: ndt_fs::FsError) -> Self {
        PlacesError::Io {
            path: e.path,
            source: e.source,
        }
    }
}
