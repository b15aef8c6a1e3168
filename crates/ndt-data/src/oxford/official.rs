//! Official NDT-Transformer processed cells (`output_files_2k/cloud_<row>_ndt.bin`,
//! `output_files_2k_20/...`, float64 `[N, 12]`) accepted as they are: no resampling (the
//! official loader's cubic `scipy.ndimage.zoom` for N != 2000 is not reproduced). A file with an
//! unexpected N is reported and handled by an explicit [`CellCountPolicy`].

use std::path::PathBuf;

use super::cellfiles::count_official_cells;
use crate::DataError;
use crate::oxford::report::{BadInput, Skipped, apply_policy};

/// What to do with an official cell file whose cell count is not the expected one (2000).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CellCountPolicy {
    /// Stop with an error naming the file (default).
    #[default]
    Error,
    /// Leave the place out of the sets and record it as skipped.
    Skip,
    /// Keep the place; its file is loaded with its own N (consumers must cope) and it is listed
    /// in the report.
    Keep,
}

/// A file whose cell count differs from the expected one.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WrongCount {
    /// The file.
    pub file: PathBuf,
    /// Its cell count.
    pub n_cells: usize,
}

/// The result of [`check_official_cells`].
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OfficialCellsReport {
    /// Files accepted.
    pub accepted: usize,
    /// Files with an unexpected N (kept or skipped according to the policy).
    pub wrong_count: Vec<WrongCount>,
    /// Indices (into the input) of the files left out.
    pub rejected: Vec<usize>,
}

/// Checks every official cell file by size (exists, whole number of 96-byte rows, N == expected).
/// Missing or truncated files follow `bad_input`; unexpected N follows `count_policy`.
pub fn check_official_cells(
    files: &[PathBuf],
    expected_cells: usize,
    count_policy: CellCountPolicy,
    bad_input: BadInput,
    skipped: &mut Vec<Skipped>,
) -> Result<OfficialCellsReport, DataError> {
    let mut report = OfficialCellsReport::default();
    for (i, file) in files.iter().enumerate() {
        let Some(n) = apply_policy(bad_input, file, count_official_cells(file), skipped)? else {
            report.rejected.push(i);
            continue;
        };
        if n != expected_cells {
            report.wrong_count.push(WrongCount {
                file: file.clone(),
                n_cells: n,
            });
            let message = format!("{n} cells, expected {expected_cells}");
            match count_policy {
                CellCountPolicy::Error => {
                    return Err(DataError::Format {
                        path: file.clone(),
                        message: format!("{message} (choose a cell-count policy: skip or keep)"),
                    });
                }
                CellCountPolicy::Skip => {
                    skipped.push(Skipped {
                        file: file.clone(),
                        line: None,
                        reason: message,
                    });
                    report.rejected.push(i);
                    continue;
                }
                CellCountPolicy::Keep => {}
            }
        }
        report.accepted += 1;
    }
    Ok(report)
}
