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

/// Several training sets as one (e.g. prepared benchmarks of several synthetic cities, lidar
/// models or seasons): item `i` of part `k` is item `offset[k] + i`. Positives stay within a
/// part; every cloud of another part is a negative (each part is its own map: two cities that
/// share a coordinate frame are still different places). Every part has the same cell count.
pub struct ConcatTraining<'a> {
    parts: Vec<&'a dyn TrainingSource>,
    /// `offsets[k]`: the first item of part `k`; `offsets[parts.len()]` = total.
    offsets: Vec<usize>,
    /// Positives in global indices.
    positives: Vec<Vec<usize>>,
    n_cells: usize,
}

impl<'a> ConcatTraining<'a> {
    /// The concatenation of `parts` (at least one, all with the same cell count).
    pub fn new(parts: Vec<&'a dyn TrainingSource>) -> Result<Self> {
        let Some(first) = parts.first() else {
            return Err(TrainError::Dataset("no training set to concatenate".into()));
        };
        let n_cells = first.n_cells();
        let mut offsets = vec![0];
        let mut positives = Vec::new();
        for (k, part) in parts.iter().enumerate() {
            if part.n_cells() != n_cells {
                return Err(TrainError::Dataset(format!(
                    "training set {k} has {} cells per cloud, set 0 has {n_cells}",
                    part.n_cells()
                )));
            }
            let base = offsets[k];
            for item in 0..part.len() {
                positives.push(part.positives(item).iter().map(|&p| base + p).collect());
            }
            offsets.push(base + part.len());
        }
        Ok(Self {
            parts,
            offsets,
            positives,
            n_cells,
        })
    }

    /// The part holding global item `item` and the item's index in it.
    pub fn locate(&self, item: usize) -> Option<(usize, usize)> {
        if item >= self.len() {
            return None;
        }
        // offsets is ascending; the part is the last offset <= item.
        let k = self.offsets.partition_point(|&o| o <= item) - 1;
        Some((k, item - self.offsets[k]))
    }

    /// Number of parts.
    pub fn parts(&self) -> usize {
        self.parts.len()
    }
}

impl CloudSource for ConcatTraining<'_> {
    fn len(&self) -> usize {
        self.offsets.last().copied().unwrap_or(0)
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn load_cells(&self, item: usize) -> Result<Vec<f32>> {
        let (k, local) = self.locate(item).ok_or_else(|| TrainError::Source {
            item,
            message: format!("out of range ({} clouds)", self.len()),
        })?;
        self.parts[k].load_cells(local)
    }
}

impl TrainingSource for ConcatTraining<'_> {
    fn positives(&self, item: usize) -> &[usize] {
        self.positives.get(item).map_or(&[], Vec::as_slice)
    }

    fn negatives(&self, item: usize) -> Cow<'_, [usize]> {
        let Some((k, local)) = self.locate(item) else {
            return Cow::Owned(Vec::new());
        };
        let (start, end) = (self.offsets[k], self.offsets[k + 1]);
        let mut out: Vec<usize> = (0..start).collect();
        out.extend(self.parts[k].negatives(local).iter().map(|&n| start + n));
        out.extend(end..self.len());
        Cow::Owned(out)
    }

    fn negative_count(&self, item: usize) -> usize {
        match self.locate(item) {
            Some((k, local)) => {
                let own = self.offsets[k + 1] - self.offsets[k];
                self.parts[k].negative_count(local) + self.len() - own
            }
            None => 0,
        }
    }

    fn is_negative(&self, item: usize, other: usize) -> bool {
        match (self.locate(item), self.locate(other)) {
            (Some((k, a)), Some((m, b))) if k == m => self.parts[k].is_negative(a, b),
            (Some(_), Some(_)) => true,
            _ => false,
        }
    }
}
