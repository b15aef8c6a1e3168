//! [`FuzzError`]: why a fuzz run could not run (its findings are results, not errors).

use std::path::{Path, PathBuf};

/// A fuzz run that could not be set up or could not save a finding.
#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    /// Reading or writing a file of the run (seeds, inputs, findings).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A seed input could not be made, or its own reader refused it.
    #[error("fuzz parser {parser}: seed: {message}")]
    Seed {
        /// The parser.
        parser: &'static str,
        /// What went wrong.
        message: String,
    },
}

impl FuzzError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        FuzzError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn seed(parser: crate::Parser, e: impl std::fmt::Display) -> Self {
        FuzzError::Seed {
            parser: parser.name(),
            message: e.to_string(),
        }
    }
}
