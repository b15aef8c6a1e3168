//! The error type of the training module.

use std::path::PathBuf;

/// Everything that can go wrong while training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The network failed.
    #[error(transparent)]
    Net(#[from] crate::NetError),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A training configuration could not be parsed or is inconsistent.
    #[error("training config {path}: {message}")]
    Config {
        /// The configuration file (empty when the config did not come from a file).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A checkpoint is malformed or does not match the model or configuration.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A training or validation source failed to provide an item.
    #[error("data source, item {item}: {message}")]
    Source {
        /// The item (row) index.
        item: usize,
        /// What is wrong.
        message: String,
    },
    /// The training set cannot make a single batch.
    #[error("training set: {0}")]
    Dataset(String),
    /// The validation callback failed.
    #[error("validation: {0}")]
    Validation(String),
    /// Writing metrics or the plot failed.
    #[error("metrics {path}: {message}")]
    Metrics {
        /// The metrics or plot file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl TrainError {
    /// An [`TrainError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

impl From<ndt_fs::FsError> for TrainError {
    fn from(e: ndt_fs::FsError) -> Self {
        TrainError::io(e.path, e.source)
    }
}

/// Result alias of the training module.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;
