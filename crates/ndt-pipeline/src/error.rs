//! [`PipelineError`]: the one error type of the pipeline level, wrapping the error of whichever
//! crate failed and naming the file (or cloud) it failed on.

use std::path::PathBuf;

/// Every error of `ndt-pipeline`.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Sampling the NDT cells failed.
    #[error(transparent)]
    Sample(#[from] ndt_sample::SampleError),
    /// The network failed (weights, config, input).
    #[error(transparent)]
    Net(#[from] ndt_net::NetError),
    /// The descriptor database failed.
    #[error(transparent)]
    Index(#[from] ndt_index::IndexError),
    /// The evaluation protocol or its reports failed.
    #[error(transparent)]
    Eval(#[from] ndt_eval::EvalError),
    /// Reading or writing a file failed.
    #[error(transparent)]
    Data(#[from] ndt_data::DataError),
    /// A sampler and a network that do not fit together.
    #[error(
        "the sampler makes {sampler} cells per cloud but the network takes {network}; build \
         the localiser with `Localiser::with_base_sampler` to take the count from the network"
    )]
    CellCountMismatch {
        /// `SamplerConfig::n_cells`.
        sampler: usize,
        /// `NetConfig::n_cells`.
        network: usize,
    },
    /// Descriptors of one width searched in a database of another.
    #[error("the network gives {network}-d descriptors but the database holds {database}-d ones")]
    DimensionMismatch {
        /// `NetConfig::output_dim`.
        network: usize,
        /// `DescriptorDb::dim`.
        database: usize,
    },
    /// A cell file whose cell count is not the network's.
    #[error(
        "{path}: {found} cells, the network expects {expected} (cells made for another network?)"
    )]
    CellFile {
        /// The cell file.
        path: PathBuf,
        /// Cells in the file.
        found: usize,
        /// The network's `n_cells`.
        expected: usize,
    },
    /// An invalid argument (a bad prior, a zero batch, a zero k).
    #[error("{0}")]
    Invalid(String),
    /// Creating a directory or writing a file failed.
    #[error("{path}: {error}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The cause (part of the message).
        error: std::io::Error,
    },
    /// An error while working on one input, named by `what` (a file, a cloud).
    #[error("{what}: {error}")]
    At {
        /// The input (e.g. the file's path).
        what: String,
        /// The cause (part of this error's message, so not repeated as its `source`).
        error: Box<PipelineError>,
    },
}

impl PipelineError {
    /// This error, said to have happened on `what` (a file path, "cloud 3").
    pub fn at(self, what: impl std::fmt::Display) -> Self {
        Self::At {
            what: what.to_string(),
            error: Box::new(self),
        }
    }
}

/// `Result` with [`PipelineError`].
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

impl From<ndt_fs::FsError> for PipelineError {
    fn from(e: ndt_fs::FsError) -> Self {
        PipelineError::Io {
            path: e.path,
            error: e.source,
        }
    }
}
