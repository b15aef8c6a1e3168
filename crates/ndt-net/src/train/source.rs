//! What training needs from a dataset, as traits (so `ndt-net` never depends on `ndt-data`),
//! and an in-memory implementation for tests and small experiments.
//!
//! Cells are raw NDT cells `[n_cells, 12]` = `[mu (3) | C row-major (9)]`, f32, in the frame of
//! the prepared dataset; any covariance scaling (`cov_scale`) is the model's business.

use std::borrow::Cow;

use super::error::{Result, TrainError};

/// A list of clouds that can be loaded by index (thread-safe: loading runs on rayon threads).
pub trait CloudSource: Send + Sync {
    /// Number of clouds.
    fn len(&self) -> usize;

    /// Whether there is no cloud.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Cells per cloud (every cloud has exactly this many).
    fn n_cells(&self) -> usize;

    /// The cells of cloud `item`, row-major `[n_cells, 12]` (length `n_cells * 12`).
    fn load_cells(&self, item: usize) -> Result<Vec<f32>>;
}

/// A training set: every cloud is also a query with its positives and negatives (indices into
/// the same list, as in the official training pickle).
pub trait TrainingSource: CloudSource {
    /// Indices of the positives of `item` (within 10 m, itself excluded).
    fn positives(&self, item: usize) -> &[usize];

    /// Indices of the negatives of `item` (beyond 50 m). Borrowed when stored,
    /// computed when the set is stored compactly (e.g. as the complement of a "near" list).
    fn negatives(&self, item: usize) -> Cow<'_, [usize]>;

    /// Number of negatives of `item` (override when cheaper than building the list).
    fn negative_count(&self, item: usize) -> usize {
        self.negatives(item).len()
    }

    /// Whether `other` is a negative of `item` (override when cheaper than searching the list:
    /// in-batch losses ask this for every pair of a step).
    fn is_negative(&self, item: usize, other: usize) -> bool {
        self.negatives(item).contains(&other)
    }
}

/// A source held in memory.
#[derive(Debug, Clone, Default)]
pub struct InMemorySource {
    /// Cells per cloud.
    pub n_cells: usize,
    /// `clouds[item]`: `[n_cells, 12]` row-major.
    pub clouds: Vec<Vec<f32>>,
    /// `positives[item]` (may be empty for a pure [`CloudSource`]).
    pub positives: Vec<Vec<usize>>,
    /// `negatives[item]` (may be empty for a pure [`CloudSource`]).
    pub negatives: Vec<Vec<usize>>,
}

impl InMemorySource {
    /// Builds a training source from clouds and 2-D positions with the official thresholds:
    /// positives within `positive_radius_m`, negatives beyond `negative_radius_m`.
    pub fn from_positions(
        n_cells: usize,
        clouds: Vec<Vec<f32>>,
        positions_m: &[[f64; 2]],
        positive_radius_m: f64,
        negative_radius_m: f64,
    ) -> Result<Self> {
        if clouds.len() != positions_m.len() {
            return Err(TrainError::Dataset(format!(
                "{} clouds but {} positions",
                clouds.len(),
                positions_m.len()
            )));
        }
        let n = clouds.len();
        let mut positives = vec![Vec::new(); n];
        let mut negatives = vec![Vec::new(); n];
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let dx = positions_m[i][0] - positions_m[j][0];
                let dy = positions_m[i][1] - positions_m[j][1];
                let d = (dx * dx + dy * dy).sqrt();
                if d <= positive_radius_m {
                    positives[i].push(j);
                } else if d > negative_radius_m {
                    negatives[i].push(j);
                }
            }
        }
        Ok(Self {
            n_cells,
            clouds,
            positives,
            negatives,
        })
    }
}

impl CloudSource for InMemorySource {
    fn len(&self) -> usize {
        self.clouds.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> Result<Vec<f32>> {
        let cells = self.clouds.get(item).ok_or_else(|| TrainError::Source {
            item,
            message: format!("out of range ({} clouds)", self.clouds.len()),
        })?;
        if cells.len() != self.n_cells * 12 {
            return Err(TrainError::Source {
                item,
                message: format!("{} values, expected {} x 12", cells.len(), self.n_cells),
            });
        }
        Ok(cells.clone())
    }
}

impl TrainingSource for InMemorySource {
    fn positives(&self, item: usize) -> &[usize] {
        self.positives.get(item).map_or(&[], Vec::as_slice)
    }

    fn negatives(&self, item: usize) -> Cow<'_, [usize]> {
        Cow::Borrowed(self.negatives.get(item).map_or(&[], Vec::as_slice))
    }
}
