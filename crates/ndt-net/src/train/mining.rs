//! Hard negative mining: a cache of eval-mode descriptors of every training cloud, refreshed
//! periodically, and the nearest negatives of a query in descriptor space.

use serde::{Deserialize, Serialize};

/// The latent cache of hard negative mining: eval-mode descriptors of every training cloud.
pub type LatentCache = Descriptors;

/// Descriptors of a list of clouds, row-major (`rows[item * dim..(item + 1) * dim]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Descriptors {
    /// Descriptor dimension.
    pub dim: usize,
    /// Row-major `[n_items, dim]`.
    pub rows: Vec<f32>,
}

impl Descriptors {
    /// Number of cached descriptors.
    pub fn len(&self) -> usize {
        self.rows.len().checked_div(self.dim).unwrap_or(0)
    }

    /// Whether the cache is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Descriptor of `item`.
    pub fn row(&self, item: usize) -> &[f32] {
        &self.rows[item * self.dim..(item + 1) * self.dim]
    }

    /// Squared Euclidean distance between the descriptors of two items (f64 accumulation).
    pub fn sq_distance(&self, a: usize, b: usize) -> f64 {
        self.row(a)
            .iter()
            .zip(self.row(b))
            .map(|(x, y)| {
                let d = f64::from(*x) - f64::from(*y);
                d * d
            })
            .sum()
    }

    /// The `k` items of `pool` nearest to `query` in descriptor space, nearest first (ties by
    /// index, so the choice is deterministic).
    pub fn nearest(&self, query: usize, pool: &[usize], k: usize) -> Vec<usize> {
        let mut scored: Vec<(f64, usize)> = pool
            .iter()
            .map(|&p| (self.sq_distance(query, p), p))
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        scored.into_iter().take(k).map(|(_, p)| p).collect()
    }
}
