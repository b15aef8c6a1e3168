//! Step 2 of G: one cell per seed from all ORIGINAL points within `radius_m` (kiddo radius search).

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::Point3;
use ndt_core::{MomentAccumulator, NdtCell};
use rayon::prelude::*;

/// The KD-tree over the original points, built once per cloud (item = point index).
pub(crate) type PointTree = ImmutableKdTree<f64, u32, 3, 32>;

/// Builds the tree of the original points.
pub(crate) fn build_tree(points: &[Point3<f64>]) -> PointTree {
    let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    ImmutableKdTree::new_from_slice(&coords)
}

/// Seeds per rayon task: small enough to balance, large enough to amortise the task.
const SEEDS_PER_TASK: usize = 128;

/// For each seed, the cell of the original points within `radius` (inclusive), or `None` below
/// `min_points`. Shifted by the seed (which lies inside its ball), so the one-pass moments are
/// stable. Output order = seed order.
pub(crate) fn estimate_cells(
    points: &[Point3<f64>],
    tree: &PointTree,
    seeds: &[Point3<f64>],
    radius: f64,
    min_points: usize,
) -> Vec<Option<NdtCell>> {
    let r2 = radius * radius;
    seeds
        .par_iter()
        .with_min_len(SEEDS_PER_TASK)
        .map(|seed| {
            let found = tree.within_unsorted::<SquaredEuclidean>(&[seed.x, seed.y, seed.z], r2);
            if found.len() < min_points {
                return None;
            }
            let mut acc = MomentAccumulator::new(seed.coords);
            for nn in &found {
                acc.push(&points[nn.item as usize]);
            }
            acc.cell()
        })
        .collect()
}
