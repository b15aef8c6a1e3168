//! Step 2 of G: one cell per seed from all ORIGINAL points within `radius`.
//!
//! Two exact backends give the same point sets: the dense bucket grid ([`PointGrid`], the fast
//! default whenever its index fits in memory) and the kiddo KD-tree (`within_unsorted`, built once
//! per cloud; used for clouds of huge extent or on request, see
//! [`crate::RadiusSearch`]). Moments are accumulated shifted by the seed, which lies inside its
//! ball, so the one-pass formula is stable.

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::Point3;
use ndt_core::{MomentAccumulator, NdtCell};
use rayon::prelude::*;

use crate::grid::{LaneSums, PointGrid};

/// The KD-tree over the original points (item = point index).
pub(crate) type PointTree = ImmutableKdTree<f64, u32, 3, 32>;

/// The radius search structure of one cloud, built once.
pub(crate) enum Searcher<'a> {
    /// Bucket grid over coordinates relative to `min`.
    Grid { grid: &'a PointGrid, min: [f64; 3] },
    /// KD-tree over the original points.
    Tree {
        tree: PointTree,
        points: &'a [Point3<f64>],
    },
}

impl<'a> Searcher<'a> {
    /// The kiddo KD-tree of the original points.
    pub(crate) fn tree(points: &'a [Point3<f64>]) -> Self {
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Searcher::Tree {
            tree: ImmutableKdTree::new_from_slice(&coords),
            points,
        }
    }

    /// The moments of the points within `radius` of `seed` (inclusive), shifted by `seed`.
    #[inline]
    fn moments(&self, seed: &Point3<f64>, radius: f64) -> MomentAccumulator {
        let mut acc = MomentAccumulator::new(seed.coords);
        match self {
            Searcher::Grid { grid, min } => {
                let q = [seed.x - min[0], seed.y - min[1], seed.z - min[2]];
                let mut sums = LaneSums::default();
                grid.sum_within(q, radius, &mut sums);
                let (n, s, ss) = sums.reduce();
                acc = MomentAccumulator::from_sums(seed.coords, n, s, ss);
            }
            Searcher::Tree { tree, points } => {
                let q = [seed.x, seed.y, seed.z];
                for nn in tree.within_unsorted::<SquaredEuclidean>(&q, radius * radius) {
                    acc.push(&points[nn.item as usize]);
                }
            }
        }
        acc
    }
}

/// Seeds per rayon task: small enough to balance, large enough to amortise the task.
const SEEDS_PER_TASK: usize = 128;

/// For each seed, the cell of the original points within `radius`, or `None` below `min_points`,
/// into `out` (cleared first). Output order = seed order.
pub(crate) fn estimate_cells(
    searcher: &Searcher<'_>,
    seeds: &[Point3<f64>],
    radius: f64,
    min_points: usize,
    out: &mut Vec<Option<NdtCell>>,
) {
    out.clear();
    let cells = seeds.par_iter().with_min_len(SEEDS_PER_TASK).map(|seed| {
        let acc = searcher.moments(seed, radius);
        if (acc.len() as usize) < min_points {
            None
        } else {
            acc.cell()
        }
    });
    out.par_extend(cells);
}
