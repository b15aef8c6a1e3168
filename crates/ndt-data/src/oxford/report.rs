//! Bad-input policy and the record of what was skipped and why.

use std::path::{Path, PathBuf};

use crate::DataError;

/// What to do with a bad input (malformed CSV row, missing or truncated submap, a scan that
/// the INS does not cover, a cell file with an unexpected cell count...).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BadInput {
    /// Stop with the error (default).
    #[default]
    Error,
    /// Leave the item out, record a [`Skipped`] entry and go on (`--skip-bad`).
    Skip,
}

/// One item left out, with the file (and line) and the reason.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Skipped {
    /// The file concerned.
    pub file: PathBuf,
    /// 1-based line, where the problem is a line of a text file.
    pub line: Option<usize>,
    /// Why it was left out.
    pub reason: String,
}

impl Skipped {
    /// A skipped line of a text file.
    pub fn at_line(file: &Path, line: usize, reason: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            line: Some(line),
            reason: reason.into(),
        }
    }

    /// A skipped item from the error that condemned it.
    pub fn from_error(file: &Path, error: &DataError) -> Self {
        let line = match error {
            DataError::Line { line, .. } => Some(*line),
            _ => None,
        };
        Self {
            file: file.to_path_buf(),
            line,
            reason: error.to_string(),
        }
    }
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The reason of an error already names its file (and line).
        let named = self.reason.starts_with(&*self.file.to_string_lossy());
        match (named, self.line) {
            (true, _) => write!(f, "{}", self.reason),
            (false, Some(line)) => write!(f, "{}:{line}: {}", self.file.display(), self.reason),
            (false, None) => write!(f, "{}: {}", self.file.display(), self.reason),
        }
    }
}

/// Applies `policy` to a fallible step on `file`: `Ok(Some(v))` on success, `Ok(None)` after
/// recording a [`Skipped`] under [`BadInput::Skip`], the error under [`BadInput::Error`].
pub fn apply_policy<T>(
    policy: BadInput,
    file: &Path,
    result: Result<T, DataError>,
    skipped: &mut Vec<Skipped>,
) -> Result<Option<T>, DataError> {
    match (result, policy) {
        (Ok(v), _) => Ok(Some(v)),
        (Err(e), BadInput::Error) => Err(e),
        (Err(e), BadInput::Skip) => {
            skipped.push(Skipped::from_error(file, &e));
            Ok(None)
        }
    }
}
