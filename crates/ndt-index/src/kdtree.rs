//! The KD-tree backend: kiddo's `ImmutableKdTree` over f64 copies of the rows (kiddo needs the
//! dimension as a const generic, so only [`KD_TREE_DIMS`] are compiled in).
//!
//! Results are made identical to the exact backend: kiddo's `nearest_n` gives the k-th distance
//! `r`; then every row within `r` (plus a relative 1e-9 margin for kiddo's own rounding) is
//! fetched with `within_unsorted`, its distance recomputed by
//! [`crate::exact::squared_distance`], and the list sorted by (distance, index). So rows tied
//! at the k-th distance are resolved by index, not by tree order.
//!
//! At 256 dimensions a KD-tree is slower than the batched scan (see `checkpoint.md`); it is kept
//! as an option and for low-dimensional data.

use std::num::NonZero;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;

use crate::exact::{finish, squared_distance};
use crate::{IndexError, Neighbour};

/// The descriptor dimensions the KD-tree backend supports.
pub const KD_TREE_DIMS: &[usize] = &[1, 2, 3, 4, 8, 16, 32, 64, 128, 256];

/// A KD-tree over `[n, dim]` rows.
pub struct KdTreeIndex {
    inner: Inner,
    dim: usize,
    rows: usize,
}

impl std::fmt::Debug for KdTreeIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdTreeIndex")
            .field("dim", &self.dim)
            .field("rows", &self.rows)
            .finish()
    }
}

macro_rules! dims {
    ($($k:literal => $v:ident),*) => {
        enum Inner {
            Empty,
            $($v(Box<ImmutableKdTree<f64, u64, $k, 32>>),)*
        }

        fn build(data: &[f32], dim: usize) -> Result<Inner, IndexError> {
            if data.is_empty() {
                return Ok(Inner::Empty);
            }
            match dim {
                $($k => {
                    let pts: Vec<[f64; $k]> = data
                        .chunks_exact($k)
                        .map(|r| std::array::from_fn(|i| r[i] as f64))
                        .collect();
                    Ok(Inner::$v(Box::new(ImmutableKdTree::new_from_slice(&pts))))
                })*
                _ => Err(IndexError::UnsupportedKdTreeDim { dim, supported: KD_TREE_DIMS }),
            }
        }

        /// (index, kiddo's squared distance) of the `k` nearest, then of all within `radius`.
        fn nearest(inner: &Inner, q: &[f32], k: usize) -> Vec<u64> {
            match inner {
                Inner::Empty => Vec::new(),
                $(Inner::$v(t) => {
                    let q: [f64; $k] = std::array::from_fn(|i| q[i] as f64);
                    let Some(kk) = NonZero::new(k) else { return Vec::new() };
                    let first = t.nearest_n::<SquaredEuclidean>(&q, kk);
                    let Some(r) = first.last().map(|n| n.distance) else { return Vec::new() };
                    let r = r * (1.0 + 1e-9) + 1e-300;
                    t.within_unsorted::<SquaredEuclidean>(&q, r).into_iter().map(|n| n.item).collect()
                })*
            }
        }
    };
}

dims!(1 => D1, 2 => D2, 3 => D3, 4 => D4, 8 => D8, 16 => D16, 32 => D32, 64 => D64, 128 => D128, 256 => D256);

impl KdTreeIndex {
    /// Builds the tree over `data`: `[n, dim]`, finite. Errors for a dimension not in
    /// [`KD_TREE_DIMS`].
    pub fn build(data: &[f32], dim: usize) -> Result<Self, IndexError> {
        Ok(KdTreeIndex {
            inner: build(data, dim)?,
            dim,
            rows: data.len() / dim.max(1),
        })
    }

    /// The `k` nearest rows of `db` (the rows the tree was built from) to `query`: `[dim]`,
    /// sorted by (distance, index).
    pub fn search(&self, db: &[f32], query: &[f32], k: usize) -> Vec<Neighbour> {
        let k = k.min(self.rows);
        let d = self.dim;
        let cands = nearest(&self.inner, query, k)
            .into_iter()
            .map(|j| {
                let j = j as usize;
                Neighbour {
                    index: j,
                    squared_distance: squared_distance(query, &db[j * d..(j + 1) * d]),
                }
            })
            .collect();
        finish(cands, k)
    }
}
