//! The exact distance every backend ranks by ([`squared_distance`]), the reference scan
//! ([`brute_force`]), and exact top-k search over a plain `&[f32]` matrix: [`ExactIndex`] keeps
//! the screening copy of the rows ([`QuantRows`]: 8-bit codes, norms and error-bound terms) so
//! that repeated searches do not recompute it, and [`search`] builds one for a single call.
//!
//! The search itself is [`crate::screen`]: a rigorous 8-bit screen, then the survivors'
//! distances recomputed exactly and sorted by (distance, index), so every result is identical
//! to [`brute_force`].

use rayon::prelude::*;

use std::sync::OnceLock;

use crate::gemm_search::RowNorms;
use crate::kernels::Kernel;
use crate::quant::QuantRows;
use crate::{IndexError, Neighbour, screen};

/// `sum_i (a_i - b_i)^2` in f64: the distance every backend reports and ranks by. Summed in
/// eight interleaved partial sums (`i mod 8`) combined in a fixed order, so it vectorises
/// while giving the same bits on every CPU and instruction set (no fused multiply-add).
#[inline]
pub fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    distance_lanes(a, b)
}

/// [`squared_distance`]'s body, inlined into each level's rerank so it vectorises at that width.
#[inline(always)]
pub(crate) fn distance_lanes(a: &[f32], b: &[f32]) -> f64 {
    const L: usize = 8;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f64; L];
    let (ca, cb) = (a.chunks_exact(L), b.chunks_exact(L));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..L {
            let d = x[l] as f64 - y[l] as f64;
            acc[l] += d * d;
        }
    }
    let mut tail = 0f64;
    for (&x, &y) in ra.iter().zip(rb) {
        let d = x as f64 - y as f64;
        tail += d * d;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Sorts by (squared distance, index) and keeps `k`.
pub(crate) fn finish(mut v: Vec<Neighbour>, k: usize) -> Vec<Neighbour> {
    v.sort_unstable_by(|a, b| {
        a.squared_distance
            .total_cmp(&b.squared_distance)
            .then(a.index.cmp(&b.index))
    });
    v.truncate(k);
    v
}

/// The reference: every distance by [`squared_distance`], sorted by (distance, index), first `k`.
/// `db`: `[n, dim]`, `query`: `[dim]`.
pub fn brute_force(db: &[f32], dim: usize, query: &[f32], k: usize) -> Vec<Neighbour> {
    let all = db
        .chunks_exact(dim.max(1))
        .enumerate()
        .map(|(index, x)| Neighbour {
            index,
            squared_distance: squared_distance(query, x),
        })
        .collect();
    finish(all, k)
}

/// Exact top-`k` of every query row. `db`: `[n, dim]`, `queries`: `[m, dim]`. Returns `m` lists
/// of `min(k, n)` neighbours sorted by (distance, index), identical to [`brute_force`] (rows or
/// queries that cannot be screened, e.g. non-finite ones, are scanned by it). Builds the
/// screening copy of `db` for this call; keep an [`ExactIndex`] to search the same rows again.
pub fn search(db: &[f32], queries: &[f32], dim: usize, k: usize) -> Vec<Vec<Neighbour>> {
    if dim == 0 {
        return zero_dim(db.len(), queries.len(), k);
    }
    let n = db.len() / dim;
    let db = &db[..n * dim];
    let queries = &queries[..queries.len() / dim * dim];
    if Kernel::detect() == Kernel::Portable && finite(db) && finite(queries) {
        return crate::gemm_search::search_with(db, &RowNorms::build(db, dim), queries, dim, k);
    }
    let quant = QuantRows::build(db, dim);
    screen::search(&quant, db, queries, k, Kernel::detect())
}

/// Whether every value is finite (what the portable `gemm` path needs).
fn finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Zero-dimensional rows: every distance is 0, so the first `k` rows in index order. With no
/// dimension the counts are ambiguous; `rows` and `queries` are taken as one value each.
fn zero_dim(rows: usize, queries: usize, k: usize) -> Vec<Vec<Neighbour>> {
    let hits: Vec<Neighbour> = (0..rows.min(k))
        .map(|index| Neighbour {
            index,
            squared_distance: 0.0,
        })
        .collect();
    vec![hits; queries]
}

/// Exact search over borrowed rows with their screening copy kept: build once, search often.
///
/// ```
/// let rows = [0.0f32, 0.0, 1.0, 1.0, 3.0, 3.0];
/// let index = ndt_index::ExactIndex::new(&rows, 2)?;
/// let hits = index.search(&[0.9, 1.2], 2)?;
/// assert_eq!((hits[0][0].index, hits[0][1].index), (1, 0));
/// # Ok::<(), ndt_index::IndexError>(())
/// ```
#[derive(Debug, Clone)]
pub struct ExactIndex<'a> {
    rows: &'a [f32],
    quant: QuantRows,
    /// The rows' norms for the portable level's search, built on its first search.
    norms: OnceLock<RowNorms>,
}

impl<'a> ExactIndex<'a> {
    /// The index of `rows` (`[n, dim]`, C order, finite).
    pub fn new(rows: &'a [f32], dim: usize) -> Result<Self, IndexError> {
        let d = crate::Descriptors::check_shape(rows, dim, "rows")?;
        let quant = QuantRows::build(rows, d);
        Ok(ExactIndex {
            rows,
            quant,
            norms: OnceLock::new(),
        })
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.quant.rows()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.quant.rows() == 0
    }

    /// The screening copy (its norms, its codes).
    pub fn quantised(&self) -> &QuantRows {
        &self.quant
    }

    /// The `k` nearest rows of every query row (`queries`: `[m, dim]`, finite), each list sorted
    /// by (distance, index) and `min(k, len)` long. One query row is split across the cores.
    pub fn search(&self, queries: &[f32], k: usize) -> Result<Vec<Vec<Neighbour>>, IndexError> {
        crate::Descriptors::check_shape(queries, self.quant.dim(), "query")?;
        let dim = self.quant.dim();
        if Kernel::detect() == Kernel::Portable && dim > 0 {
            // Rows and queries are finite (checked at construction and above).
            let norms = self.norms.get_or_init(|| RowNorms::build(self.rows, dim));
            return Ok(crate::gemm_search::search_with(
                self.rows, norms, queries, dim, k,
            ));
        }
        Ok(screen::search(
            &self.quant,
            self.rows,
            queries,
            k,
            Kernel::detect(),
        ))
    }
}

/// [`search`] over finite `db` (`[n, dim]`) and `queries` with the screening copy from `quant`
/// or, on the portable level, the row norms from `norms` (what [`crate::DescriptorDb`] keeps,
/// each built on its first call).
pub(crate) fn search_with<'q>(
    quant: impl FnOnce() -> &'q QuantRows,
    norms: impl FnOnce() -> &'q RowNorms,
    db: &[f32],
    dim: usize,
    queries: &[f32],
    k: usize,
) -> Vec<Vec<Neighbour>> {
    if dim == 0 {
        return zero_dim(db.len(), queries.len(), k);
    }
    if Kernel::detect() == Kernel::Portable {
        return crate::gemm_search::search_with(db, norms(), queries, dim, k);
    }
    screen::search(quant(), db, queries, k, Kernel::detect())
}

/// Brute force over every query in parallel (the fallback of unscreenable inputs).
pub(crate) fn brute_force_all(
    db: &[f32],
    dim: usize,
    queries: &[f32],
    k: usize,
) -> Vec<Vec<Neighbour>> {
    queries
        .par_chunks_exact(dim.max(1))
        .map(|q| brute_force(db, dim, q, k))
        .collect()
}
