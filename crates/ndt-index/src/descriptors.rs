//! [`Descriptors`]: a matrix of finite f32 descriptors, `[rows, dim]` in C order, owned or
//! memory-mapped from an npy file. Holding one proves every value is finite.

use std::path::Path;

use crate::IndexError;
use crate::npy::{self, Storage};

/// `[rows, dim]` finite f32 values in C order (row `i` is `as_slice()[i * dim..(i + 1) * dim]`).
#[derive(Debug)]
pub struct Descriptors {
    rows: usize,
    dim: usize,
    data: Storage,
}

/// The first non-finite value of `data` as an error.
fn check_finite(data: &[f32], dim: usize, source_name: &str) -> Result<(), IndexError> {
    match data.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(IndexError::NonFinite {
            source_name: source_name.to_string(),
            row: i / dim.max(1),
            col: i % dim.max(1),
            value: data[i],
        }),
    }
}

impl Descriptors {
    /// Checks that `data` is whole rows of `dim` finite values; returns `dim`.
    pub(crate) fn check_shape(
        data: &[f32],
        dim: usize,
        source_name: &str,
    ) -> Result<usize, IndexError> {
        if dim == 0 && !data.is_empty() {
            return Err(IndexError::InvalidSearch(format!(
                "{source_name}: dimension 0"
            )));
        }
        if dim > 0 && !data.len().is_multiple_of(dim) {
            return Err(IndexError::RowCount {
                context: format!(
                    "{source_name}: {} values are not whole rows of {dim}",
                    data.len()
                ),
                expected: data.len().div_ceil(dim),
                found: data.len() / dim,
            });
        }
        check_finite(data, dim, source_name)?;
        Ok(dim)
    }

    /// Wraps `data` (`[rows, dim]`, C order); errors if its length is not a multiple of `dim`
    /// or a value is not finite. `source_name` names the data in errors.
    pub fn from_vec(data: Vec<f32>, dim: usize, source_name: &str) -> Result<Self, IndexError> {
        Self::check_shape(&data, dim, source_name)?;
        let rows = data.len().checked_div(dim).unwrap_or(0);
        Ok(Descriptors {
            rows,
            dim,
            data: Storage::Owned(data),
        })
    }

    /// An empty matrix of dimension `dim`.
    pub fn empty(dim: usize) -> Self {
        Descriptors {
            rows: 0,
            dim,
            data: Storage::Owned(Vec::new()),
        }
    }

    /// Reads a `[rows, dim]` npy matrix (`<f4` is memory-mapped without a copy; `>f4`, `<f8`,
    /// `>f8` and Fortran order are converted). Checks every value is finite (one pass over the
    /// file). The file must not be truncated by another process while the map lives.
    pub fn read_npy(path: &Path) -> Result<Self, IndexError> {
        let m = npy::read_f32_matrix(path)?;
        check_finite(m.data.as_slice(), m.cols, &path.display().to_string())?;
        Ok(Descriptors {
            rows: m.rows,
            dim: m.cols,
            data: m.data,
        })
    }

    /// Writes the matrix as a `<f4` npy file, atomically.
    pub fn write_npy(&self, path: &Path) -> Result<(), IndexError> {
        let bytes = npy::f32_matrix_bytes(self.as_slice(), self.rows, self.dim);
        Ok(ndt_fs::write(path, &bytes)?)
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the values are a zero-copy view of a mapped file.
    pub fn is_mapped(&self) -> bool {
        matches!(self.data, Storage::Mapped { .. })
    }

    /// All values, `[rows, dim]` C order.
    pub fn as_slice(&self) -> &[f32] {
        self.data.as_slice()
    }

    /// Row `i`: `[dim]`. Panics if `i >= rows` (an index bug, not user input).
    pub fn row(&self, i: usize) -> &[f32] {
        &self.as_slice()[i * self.dim..(i + 1) * self.dim]
    }

    /// Appends rows (`[n, dim]`, C order); a mapped matrix is copied into memory first.
    pub fn extend(&mut self, rows: &[f32], source_name: &str) -> Result<(), IndexError> {
        if self.dim == 0 || !rows.len().is_multiple_of(self.dim) {
            return Err(IndexError::DimensionMismatch {
                context: format!("{source_name}: {} values added", rows.len()),
                expected: self.dim,
                found: rows.len(),
            });
        }
        check_finite(rows, self.dim, source_name)?;
        self.data.make_owned().extend_from_slice(rows);
        self.rows += rows.len() / self.dim;
        Ok(())
    }

    /// Errors unless there are `expected` rows; `context` names the matrix and what it describes.
    pub fn expect_rows(&self, expected: usize, context: &str) -> Result<(), IndexError> {
        if self.rows != expected {
            return Err(IndexError::RowCount {
                context: context.to_string(),
                expected,
                found: self.rows,
            });
        }
        Ok(())
    }
}

impl Clone for Descriptors {
    fn clone(&self) -> Self {
        Descriptors {
            rows: self.rows,
            dim: self.dim,
            data: Storage::Owned(self.as_slice().to_vec()),
        }
    }
}
