//! The one error type of `ndt-index`. Variants name the file (or say "query") and the problem.

use std::path::PathBuf;

/// Errors of `ndt-index`.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// An IO error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file (npy matrix, places list) that is not what its format requires.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A NaN or infinite descriptor value.
    #[error("{source_name}: row {row}, column {col} is {value} (descriptors must be finite)")]
    NonFinite {
        /// The file, or a description such as `query`.
        source_name: String,
        /// Row of the bad value.
        row: usize,
        /// Column of the bad value.
        col: usize,
        /// The value.
        value: f32,
    },
    /// Descriptors of different dimensions meeting (database vs query, or an add).
    #[error("{context}: dimension {found}, expected {expected}")]
    DimensionMismatch {
        /// What was compared, e.g. `query_descriptors_1.npy vs database_descriptors_0.npy`.
        context: String,
        /// The expected dimension.
        expected: usize,
        /// The dimension found.
        found: usize,
    },
    /// A descriptor matrix whose row count does not match what it describes.
    #[error("{context}: {found} rows, expected {expected}")]
    RowCount {
        /// The file or buffer and what it should match.
        context: String,
        /// Rows expected.
        expected: usize,
        /// Rows found.
        found: usize,
    },
    /// A KD-tree over a dimension the KD-tree backend is not compiled for.
    #[error(
        "the KD-tree backend supports dimensions {supported:?}, not {dim}; use the exact backend"
    )]
    UnsupportedKdTreeDim {
        /// The dimension asked for.
        dim: usize,
        /// The compiled dimensions.
        supported: &'static [usize],
    },
    /// An approximate index that does not belong to the database it is used with (built
    /// from other rows, or rows were added since).
    #[error(
        "{context}: the approximate index is stale: {message}; rebuild it (ndt index build --approximate)"
    )]
    StaleIndex {
        /// The index file or the search.
        context: String,
        /// What differs.
        message: String,
    },
    /// An approximate search of a database without a usable approximate index (none built,
    /// or the saved one damaged or stale: the message says which).
    #[error("{0}")]
    NoApproximateIndex(String),
    /// Bad search arguments (k = 0, a negative radius...).
    #[error("invalid search: {0}")]
    InvalidSearch(String),
}

impl From<ndt_fs::FsError> for IndexError {
    fn from(e: ndt_fs::FsError) -> Self {
        IndexError::Io {
            path: e.path,
            source: e.source,
        }
    }
}
