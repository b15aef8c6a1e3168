//! [`SynthError`]: the one error type of the synthetic city generator.

use std::path::PathBuf;

use ndt_data::DataError;

/// Errors of the synthetic city generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The configuration cannot be generated (or names something that does not exist).
    #[error("synthetic city: {0}")]
    Config(String),
    /// A file or folder of the output could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The figure could not be drawn.
    #[error("{path}: drawing the figure: {message}")]
    Figure {
        /// The PNG being drawn.
        path: PathBuf,
        /// What plotters reported.
        message: String,
    },
    /// A dataset file (benchmark layout, cloud) could not be written or read back.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The baselines' descriptors could not be stored.
    #[error(transparent)]
    Index(#[from] ndt_index::IndexError),
    /// The baselines could not be evaluated.
    #[error(transparent)]
    Eval(#[from] ndt_eval::EvalError),
}

impl From<ndt_fs::FsError> for SynthError {
    fn from(e: ndt_fs::FsError) -> Self {
        SynthError::Io {
            path: e.path,
            source: e.source,
        }
    }
}
