//! [`PickleError`]: a pickle that cannot be read or written, naming the file.

use std::path::PathBuf;

/// A pickle that cannot be read, decoded or written.
#[derive(Debug, thiserror::Error)]
pub enum PickleError {
    /// An IO error on the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A pickle that cannot be decoded: unknown opcode, truncation, bad argument, a decoded
    /// value beyond the expansion budget.
    #[error("{path}: pickle byte {offset}: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Byte offset of the opcode (or argument) at fault.
        offset: usize,
        /// What is wrong.
        message: String,
    },
}
