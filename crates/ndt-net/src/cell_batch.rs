//! [`CellBatch`]: the network's input, `[clouds, n_cells, 12]` rows of NDT cells, built from
//! [`NdtCell`]s (or from official `[n_cells, 12]` rows) with the cell count checked once, so a
//! forward never sees a loose `&[f32]` of the wrong length.

use ndt_core::NdtCell;

use crate::NetError;

/// A batch of clouds for the network: each cloud exactly `n_cells` cells, stored as the official
/// rows `[mu (3) | C (9, row-major, unscaled)]` in f32, `[clouds, n_cells, 12]` row-major.
///
/// ```
/// use ndt_core::{NdtCell, nalgebra::{Matrix3, Vector3}};
/// use ndt_net::CellBatch;
/// let cell = NdtCell { mean: Vector3::new(1.0, 2.0, 3.0), cov: Matrix3::identity(), n_points: 5 };
/// let mut batch = CellBatch::new(2);
/// batch.push(&[cell.clone(), cell.clone()])?;
/// assert_eq!((batch.clouds(), batch.n_cells()), (1, 2));
/// assert!(batch.push(&[cell]).is_err()); // one cell, the batch holds clouds of 2
/// # Ok::<(), ndt_net::NetError>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct CellBatch {
    rows: Vec<f32>,
    n_cells: usize,
    clouds: usize,
}

impl CellBatch {
    /// An empty batch of clouds of `n_cells` cells each.
    pub fn new(n_cells: usize) -> Self {
        Self {
            rows: Vec::new(),
            n_cells,
            clouds: 0,
        }
    }

    /// An empty batch with room for `clouds` clouds.
    pub fn with_capacity(n_cells: usize, clouds: usize) -> Self {
        Self {
            rows: Vec::with_capacity(clouds * n_cells * 12),
            n_cells,
            clouds: 0,
        }
    }

    /// One cloud's cells as a batch of one.
    pub fn one(cells: &[NdtCell]) -> Self {
        Self {
            rows: NdtCell::rows_f32(cells),
            n_cells: cells.len(),
            clouds: 1,
        }
    }

    /// A batch of every cloud of `clouds`, each of which must hold `n_cells` cells.
    pub fn from_clouds<C: AsRef<[NdtCell]>>(
        clouds: &[C],
        n_cells: usize,
    ) -> Result<Self, NetError> {
        let mut batch = Self::with_capacity(n_cells, clouds.len());
        for cloud in clouds {
            batch.push(cloud.as_ref())?;
        }
        Ok(batch)
    }

    /// Official rows `[clouds, n_cells, 12]` row-major as they are (e.g. read from a golden
    /// file); their length must be a whole number of clouds and every value finite.
    pub fn from_rows(rows: Vec<f32>, n_cells: usize) -> Result<Self, NetError> {
        let per = n_cells * 12;
        if per == 0 || !rows.len().is_multiple_of(per) {
            return Err(NetError::InvalidInput(format!(
                "{} values are not a whole number of clouds of {n_cells} cells x 12",
                rows.len()
            )));
        }
        if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
            return Err(NetError::InvalidInput(format!(
                "non-finite value {} at cloud {}, cell {}, channel {}",
                rows[i],
                i / per,
                (i % per) / 12,
                i % 12
            )));
        }
        Ok(Self {
            clouds: rows.len() / per,
            rows,
            n_cells,
        })
    }

    /// Appends one cloud; an error naming both counts if it does not hold `n_cells` cells.
    pub fn push(&mut self, cells: &[NdtCell]) -> Result<(), NetError> {
        if cells.len() != self.n_cells {
            return Err(NetError::CellCount {
                cloud: self.clouds,
                found: cells.len(),
                expected: self.n_cells,
            });
        }
        self.rows
            .extend(cells.iter().flat_map(|c| c.to_row12().map(|v| v as f32)));
        self.clouds += 1;
        Ok(())
    }

    /// Appends every cloud of `other` (same cell count).
    pub fn append(&mut self, other: &CellBatch) -> Result<(), NetError> {
        if other.n_cells != self.n_cells {
            return Err(NetError::CellCount {
                cloud: self.clouds,
                found: other.n_cells,
                expected: self.n_cells,
            });
        }
        self.rows.extend_from_slice(&other.rows);
        self.clouds += other.clouds;
        Ok(())
    }

    /// Cells per cloud.
    pub fn n_cells(&self) -> usize {
        self.n_cells
    }

    /// Clouds in the batch.
    pub fn clouds(&self) -> usize {
        self.clouds
    }

    /// `true` when the batch holds no cloud.
    pub fn is_empty(&self) -> bool {
        self.clouds == 0
    }

    /// The rows, `[clouds, n_cells, 12]` row-major.
    pub fn rows(&self) -> &[f32] {
        &self.rows
    }

    /// Removes every cloud, keeping the allocation.
    pub fn clear(&mut self) {
        self.rows.clear();
        self.clouds = 0;
    }
}
