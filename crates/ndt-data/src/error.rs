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
    /// An empty file, or a file that holds no point or cell.
    #[error("{path}: empty file ({what})")]
    Empty {
        /// The file.
        path: PathBuf,
        /// What was expected in it (e.g. "no points").
        what: String,
    },
    /// A file that ends before its format or header says it should.
    #[error("{path}: truncated file: {message}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What was expected and what was found.
        message: String,
    },
    /// A cloud file whose points are not valid (e.g. a NaN or infinite coordinate).
    #[error("{path}: invalid point cloud: {source}")]
    InvalidCloud {
        /// The file.
        path: PathBuf,
        /// Why `ndt_core::Cloud` refused the points.
        source: ndt_core::CoreError,
    },
    /// A cloud point with a NaN or infinite coordinate, where such points are not dropped
    /// (`cloud_io::NonFinite`).
    #[error(
        "{path}: point {index} is not finite: ({x}, {y}, {z}); to drop such points pass \
         --drop-non-finite (NonFinite::Drop)"
    )]
    NonFinitePoint {
        /// The file.
        path: PathBuf,
        /// Index of the point in the file (0-based).
        index: usize,
        /// x coordinate.
        x: f64,
        /// y coordinate.
        y: f64,
        /// z coordinate.
        z: f64,
    },
    /// A cell file with a NaN or infinite value.
    #[error("{path}: cell {index} has a non-finite value")]
    NonFiniteCell {
        /// The file.
        path: PathBuf,
        /// Index of the offending cell (0-based row).
        index: usize,
    },
    /// A cell whose covariance is not a covariance (asymmetric, not positive semi-definite).
    #[error("{path}: cell {index}: {defect}")]
    BadCovariance {
        /// The file.
        path: PathBuf,
        /// Index of the offending cell (0-based row).
        index: usize,
        /// What is wrong (part of the message).
        defect: ndt_core::CovarianceDefect,
    },
    /// A file whose format cannot be told from its name.
    #[error("{path}: unknown point cloud format (extension {extension:?}); name one explicitly")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// Its extension (empty if none).
        extension: String,
    },
    /// A malformed line of a text file (CSV row, timestamps line, extrinsics line).
    #[error("{path}:{line}: {message}")]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A Python pickle that cannot be read or decoded: unknown opcode, truncation, bad
    /// argument, a pickle bomb (`ndt-pickle`'s error, naming the file).
    #[error(transparent)]
    Pickle(#[from] ndt_pickle::PickleError),
    /// A pickle that decodes but does not have the shape of the official benchmark pickle
    /// (`oxford.md` section 3); `location` says where in it (e.g. `run 2, key 17, "northing"`).
    #[error("{path}: {location}: {message}")]
    PickleShape {
        /// The file.
        path: PathBuf,
        /// Where in the pickle's structure.
        location: String,
        /// What is wrong.
        message: String,
    },
    /// A benchmark dataset that is inconsistent as a whole (e.g. a run list naming a missing run).
    #[error("{path}: {message}")]
    Dataset {
        /// The dataset root or the file concerned.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl From<ndt_fs::FsError> for DataError {
    fn from(e: ndt_fs::FsError) -> Self {
        DataError::Io {
            path: e.path,
            source: e.source,
        }
    }
}

impl From<ndt_places::PlacesError> for DataError {
    fn from(e: ndt_places::PlacesError) -> Self {
        match e {
            ndt_places::PlacesError::Io { path, source } => DataError::Io { path, source },
            ndt_places::PlacesError::Format { path, message } => {
                DataError::Format { path, message }
            }
            ndt_places::PlacesError::Csv {
                path,
                line,
                message,
            } => DataError::Line {
                path,
                line,
                message,
            },
        }
    }
}
