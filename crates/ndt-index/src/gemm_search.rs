//! The exact search of the portable level: `||x||^2 - 2 q.x` keys from batched f32 matrix
//! products (the `gemm` crate, with its own run-time dispatch and NEON kernels on aarch64), kept
//! within a rigorous rounding-error margin of the k-th best key, then the survivors' distances
//! recomputed in f64 ([`squared_distance`]) and sorted by (distance, index): identical to
//! [`crate::exact::brute_force`]. On CPUs without AVX2 the integer screen of [`crate::screen`]
//! has no vector kernel, so this path (the one before the screen existed) serves them.
//!
//! The margin: `e = 2 (d + 4) eps_f32 (||q|| + max ||x||)^2` bounds the rounding error of a key
//! (the standard `gamma_n` bound of a dot product in any summation order), so every row whose
//! true distance is within the true top k survives. Parallel over query blocks (rayon); each
//! block streams the database in blocks of [`DB_BLOCK`] rows.

use rayon::prelude::*;

use crate::Neighbour;
use crate::exact::{finish, squared_distance};

/// Database rows per matrix product.
const DB_BLOCK: usize = 1024;

/// The squared f32 norms of a matrix's rows, `[n]`, and the largest norm: what the keys and
/// the margin need besides the rows. Kept by [`crate::ExactIndex`] and [`crate::DescriptorDb`]
/// so that repeated portable searches do not recompute them; extended when rows are appended.
#[derive(Debug, Clone, Default)]
pub(crate) struct RowNorms {
    squared: Vec<f32>,
    /// `sqrt(max squared)`.
    max_norm: f64,
}

impl RowNorms {
    /// The norms of `data` (`[n, dim]`, finite, `dim > 0`).
    pub(crate) fn build(data: &[f32], dim: usize) -> Self {
        let mut n = RowNorms::default();
        n.extend(data, dim);
        n
    }

    /// Brings the norms up to date with `data`, the whole matrix, whose first `self.len()`
    /// rows are the ones already done (rows were appended).
    pub(crate) fn extend(&mut self, data: &[f32], dim: usize) {
        let done = self.squared.len();
        let new: Vec<f32> = data[(done * dim).min(data.len())..]
            .par_chunks_exact(dim)
            .map(|r| r.iter().map(|x| x * x).sum())
            .collect();
        self.squared.extend(new);
        self.max_norm = self.squared.iter().fold(0f32, |a, &b| a.max(b)).sqrt() as f64;
    }
}

/// `out[i * n + j] = q_i . x_j` for `q`: `[m, dim]`, `x`: `[n, dim]`, `out`: `[m, n]`.
pub(crate) fn gram(q: &[f32], x: &[f32], dim: usize, out: &mut [f32]) {
    let m = q.len() / dim;
    let n = x.len() / dim;
    debug_assert_eq!(out.len(), m * n);
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: `q` is m x dim row-major (row stride dim, column stride 1), `x^T` is read as
    // dim x n with row stride 1 and column stride dim, `out` is m x n row-major; all three
    // buffers have exactly those lengths (checked by the callers' slicing) and `out` does not
    // alias the inputs. `read_dst = false` so `out`'s old contents are ignored.
    unsafe {
        gemm::gemm(
            m,
            n,
            dim,
            out.as_mut_ptr(),
            1,
            n as isize,
            false,
            q.as_ptr(),
            1,
            dim as isize,
            x.as_ptr(),
            dim as isize,
            1,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Keeps the candidates with key <= the k-th smallest key + `margin`; returns the new threshold.
fn prune(c: &mut Vec<(f32, u32)>, k: usize, margin: f32) -> f32 {
    if c.len() <= k {
        return f32::INFINITY;
    }
    let (_, kth, _) = c.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
    let t = kth.0 + margin;
    c.retain(|&(key, _)| key <= t);
    t
}

/// Exact top-`k` of every query row. `db`: `[n, dim]`, `queries`: `[m, dim]`, both finite.
/// Returns `m` lists of `min(k, n)` neighbours sorted by (distance, index).
#[cfg(test)]
pub(crate) fn search(db: &[f32], queries: &[f32], dim: usize, k: usize) -> Vec<Vec<Neighbour>> {
    search_with(db, &RowNorms::build(db, dim.max(1)), queries, dim, k)
}

/// [`search`] with the rows' norms kept by the caller (`norms` of exactly `db`).
pub(crate) fn search_with(
    db: &[f32],
    norms: &RowNorms,
    queries: &[f32],
    dim: usize,
    k: usize,
) -> Vec<Vec<Neighbour>> {
    let n = db.len() / dim.max(1);
    let m = queries.len() / dim.max(1);
    if m == 0 {
        return Vec::new();
    }
    let k = k.min(n);
    if k == 0 || dim == 0 {
        return (0..m)
            .map(|_| {
                finish(
                    (0..n)
                        .map(|index| Neighbour {
                            index,
                            squared_distance: 0.0,
                        })
                        .collect(),
                    k,
                )
            })
            .collect();
    }
    debug_assert_eq!(norms.squared.len(), n);
    let max_norm = norms.max_norm;
    let norms = &norms.squared;
    let threads = rayon::current_num_threads().max(1);
    // Several blocks per thread so that work stealing evens out busy cores; 256 rows keep the
    // products efficient while the database is streamed from memory only m / 256 times.
    let q_block = m.div_ceil(4 * threads).clamp(8, 256);
    let gamma = 2.0 * (dim as f64 + 4.0) * f32::EPSILON as f64;
    queries
        .par_chunks(q_block * dim)
        .flat_map_iter(|qb| {
            let mq = qb.len() / dim;
            let margins: Vec<f32> = qb
                .chunks_exact(dim)
                .map(|q| {
                    let qn = q.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt();
                    (2.0 * gamma * (qn + max_norm).powi(2)) as f32 * 1.0001 + f32::MIN_POSITIVE
                })
                .collect();
            let mut cands: Vec<Vec<(f32, u32)>> = (0..mq)
                .map(|_| Vec::with_capacity(4 * k + DB_BLOCK))
                .collect();
            let mut thresh = vec![f32::INFINITY; mq];
            let mut g = vec![0f32; mq * DB_BLOCK];
            for (b, xb) in db.chunks(DB_BLOCK * dim).enumerate() {
                let nb = xb.len() / dim;
                let j0 = b * DB_BLOCK;
                let g = &mut g[..mq * nb];
                gram(qb, xb, dim, g);
                let xn = &norms[j0..j0 + nb];
                for i in 0..mq {
                    let row = &g[i * nb..(i + 1) * nb];
                    let t = thresh[i];
                    let c = &mut cands[i];
                    collect_below(row, xn, t, j0 as u32, c);
                    if c.len() > 4 * k.max(16) {
                        thresh[i] = prune(c, k, margins[i]);
                    }
                }
            }
            let db = &db;
            cands
                .into_iter()
                .zip(qb.chunks_exact(dim))
                .zip(margins)
                .map(move |((mut c, q), margin)| {
                    prune(&mut c, k, margin);
                    let exact = c
                        .into_iter()
                        .map(|(_, j)| {
                            let j = j as usize;
                            Neighbour {
                                index: j,
                                squared_distance: squared_distance(q, &db[j * dim..(j + 1) * dim]),
                            }
                        })
                        .collect();
                    finish(exact, k)
                })
        })
        .collect()
}

/// Pushes `(xn_j - 2 g_j, j0 + j)` for every `j` whose key is <= `t`. Chunks of 16 are tested
/// with a vectorisable minimum first, since after the first blocks almost nothing passes.
#[inline]
fn collect_below(g: &[f32], xn: &[f32], t: f32, j0: u32, out: &mut Vec<(f32, u32)>) {
    const W: usize = 16;
    let mut keys = [0f32; W];
    let full = g.len() / W * W;
    let mut j = 0;
    while j < full {
        let mut lo = f32::INFINITY;
        for l in 0..W {
            keys[l] = xn[j + l] - 2.0 * g[j + l];
            lo = lo.min(keys[l]);
        }
        if lo <= t {
            for (l, &key) in keys.iter().enumerate() {
                if key <= t {
                    out.push((key, j0 + (j + l) as u32));
                }
            }
        }
        j += W;
    }
    for jj in full..g.len() {
        let key = xn[jj] - 2.0 * g[jj];
        if key <= t {
            out.push((key, j0 + jj as u32));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exact::brute_force;

    #[test]
    fn gemm_search_equals_brute_force() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        };
        for (n, dim, m, k) in [
            (0, 4, 2, 3),
            (5, 3, 2, 9),
            (2100, 37, 19, 25),
            (3000, 256, 3, 1),
        ] {
            let mut db: Vec<f32> = (0..n * dim).map(|_| next()).collect();
            if n > 10 {
                // Duplicates and ties.
                let (a, b) = db.split_at_mut(5 * dim);
                b[..dim].copy_from_slice(&a[..dim]);
            }
            let q: Vec<f32> = (0..m * dim).map(|_| next()).collect();
            let got = search(&db, &q, dim, k);
            for (i, hits) in got.iter().enumerate() {
                let want = brute_force(&db, dim, &q[i * dim..(i + 1) * dim], k);
                assert_eq!(hits, &want, "n {n} dim {dim} query {i}");
            }
        }
    }

    #[test]
    fn extended_norms_equal_fresh_ones_and_search_the_same() {
        let dim = 19;
        let data: Vec<f32> = (0..700 * dim)
            .map(|i| ((i * 7919 % 1013) as f32 / 1013.0) - 0.5)
            .collect();
        let mut kept = RowNorms::build(&data[..300 * dim], dim);
        kept.extend(&data, dim);
        let fresh = RowNorms::build(&data, dim);
        assert_eq!(kept.squared, fresh.squared);
        assert_eq!(kept.max_norm, fresh.max_norm);
        let q = &data[5 * dim..8 * dim];
        let got = search_with(&data, &kept, q, dim, 10);
        for (i, hits) in got.iter().enumerate() {
            assert_eq!(
                hits,
                &brute_force(&data, dim, &q[i * dim..(i + 1) * dim], 10)
            );
        }
    }
}
