//! [`sample_cells`] and [`sample_many`]: the three steps of G wired together.

use ndt_core::{Cloud, GaussianCell, NdtCell};
use rayon::prelude::*;

use crate::downsample::{GridFrame, downsample};
use crate::estimate::{build_tree, estimate_cells};
use crate::prune::prune;
use crate::{SampleError, SamplerConfig};

/// Exactly `n_cells` cells of one cloud, with what the filter chose on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// The cells, `n_cells` of them, in voxel-key order of their seeds (deterministic). Raw
    /// (unregularised) covariances.
    pub cells: Vec<NdtCell>,
    /// Voxel size of step 1 (cloud units).
    pub voxel_size_m: f64,
    /// Seeds (occupied voxels) of step 1.
    pub n_seeds: usize,
    /// Cells with at least `min_points_per_cell` points after step 2 (before pruning).
    pub n_usable: usize,
    /// Whether the seed count landed inside the tolerance window (otherwise the closest count
    /// `>= n_cells` was taken).
    pub seeds_in_window: bool,
    /// Count passes of the voxel size search (all attempts).
    pub voxel_iterations: usize,
}

/// Runs the filter G on one cloud: exactly `config.n_cells` cells, or an error saying why not.
///
/// Deterministic: the same cloud and config give the same cells, bit for bit, on any number of
/// threads (rayon only parallelises independent per-seed work, collected in seed order).
pub fn sample_cells(cloud: &Cloud, config: &SamplerConfig) -> Result<Sampled, SampleError> {
    config.validate()?;
    let k = config.n_cells;
    let points = cloud.points();
    if points.is_empty() {
        return Err(SampleError::EmptyCloud { needed: k });
    }
    if points.len() < k {
        return Err(SampleError::TooFewPoints {
            points: points.len(),
            needed: k,
        });
    }
    let frame = GridFrame::of(points);
    let tree = build_tree(points);
    let reg = config.regularisation();
    let mut target = config.seed_target();
    let mut iterations = 0;
    let mut attempt = 0;
    loop {
        let seeds = downsample(
            points,
            &frame,
            target,
            config.tolerance,
            k,
            config.max_voxel_iterations,
        )
        .map_err(|e| SampleError::TooFewSeeds {
            seeds: e.max_seeds,
            voxel_size_m: e.voxel_size,
            points: points.len(),
            needed: k,
        })?;
        iterations += seeds.iterations;
        let estimated = estimate_cells(
            points,
            &tree,
            &seeds.centroids,
            config.radius_m,
            config.min_points_per_cell,
        );
        let mut keys = Vec::with_capacity(estimated.len());
        let mut cells = Vec::with_capacity(estimated.len());
        for (cell, &key) in estimated.into_iter().zip(&seeds.keys) {
            if let Some(cell) = cell {
                keys.push(key);
                cells.push(cell);
            }
        }
        let n_usable = cells.len();
        if n_usable < k {
            // Not enough seeds have enough points: ask for more seeds, if the grid can give them.
            let more = target * (k as f64 / n_usable.max(1) as f64) * 1.1;
            if attempt < config.max_retries && seeds.centroids.len() < points.len() {
                attempt += 1;
                target = more;
                continue;
            }
            return Err(SampleError::TooFewCells {
                usable: n_usable,
                seeds: seeds.centroids.len(),
                min_points: config.min_points_per_cell,
                radius_m: config.radius_m,
                points: points.len(),
                needed: k,
            });
        }
        let gauss: Vec<GaussianCell> = cells
            .par_iter()
            .with_min_len(256)
            .map(|c| GaussianCell::new(c, &reg))
            .collect::<Result<_, _>>()
            .map_err(|source| SampleError::DegenerateCell { index: 0, source })?;
        let n_points: Vec<u32> = cells.iter().map(|c| c.n_points).collect();
        let kept = prune(&keys, &gauss, &n_points, k);
        let cells = kept.into_iter().map(|i| cells[i]).collect();
        return Ok(Sampled {
            cells,
            voxel_size_m: seeds.voxel_size,
            n_seeds: seeds.centroids.len(),
            n_usable,
            seeds_in_window: seeds.in_window,
            voxel_iterations: iterations,
        });
    }
}

/// [`sample_cells`] on many clouds in parallel (rayon across clouds); results in input order.
pub fn sample_many(clouds: &[Cloud], config: &SamplerConfig) -> Vec<Result<Sampled, SampleError>> {
    clouds.par_iter().map(|c| sample_cells(c, config)).collect()
}
