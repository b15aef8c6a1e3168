//! The approximate backend for large databases: an inverted-file index ([`IvfIndex`]).
//!
//! - **Coarse quantiser.** `lists` centroids from seeded k-means over a sample of the rows
//!   ([`kmeans`]); every row belongs to the list of its nearest centroid.
//! - **Lists.** The rows are laid out list after list (`ids[p]` is the database row at position
//!   `p`; list `l` holds positions `offsets[l]..offsets[l + 1]`, rows ascending inside a list),
//!   and the 8-bit screening copy of the exact search ([`crate::quant::QuantRows`]) is built in
//!   that order: 1 byte per value, no second f32 copy.
//! - **Search.** A query's `nprobe` nearest centroids name the lists to scan; the groups of
//!   those lists are screened with the exact search's rigorous bounds ([`crate::screen`]), and
//!   the survivors' distances are recomputed in f64 against the database's own f32 rows. So
//!   the result is the exact top k *of the probed lists*, with exact distances; it misses a true
//!   neighbour only when that row's list was not probed (recall, not distance, is approximate).
//!   Groups of 16 positions may straddle two lists: the neighbour list's rows in a shared group
//!   are scanned too, which only adds candidates.
//! - **File** ([`file`]): `approximate.ivf` beside the database's `descriptors.npy`, memory-mapped
//!   on open; it records a fingerprint of the descriptors it was built from, so an index that no
//!   longer matches its database (rows added, file replaced) is refused, never silently used.
//!
//! Instruction sets: the screen's kernels (AVX-512, AVX2, portable) via [`ndt_cpu::isa`], so
//! every level gives the same neighbours.

mod file;
mod kmeans;

use std::ops::Range;

use rayon::prelude::*;

use crate::exact::finish;
use crate::kernels::Kernel;
use crate::quant::{GROUP, QuantRows};
use crate::{Descriptors, IndexError, Neighbour};

pub use file::IVF_FILE;

/// How an [`IvfIndex`] is built.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IvfConfig {
    /// Number of lists; `None`: [`IvfConfig::default_lists`] of the row count.
    pub lists: Option<usize>,
    /// k-means sample size per list (faiss warns below 39); the sample is capped at the rows.
    pub train_rows_per_list: usize,
    /// Lloyd iterations.
    pub iterations: usize,
    /// Seed of the sample, the initial centroids and the empty-cluster splits.
    pub seed: u64,
}

impl Default for IvfConfig {
    fn default() -> Self {
        IvfConfig {
            lists: None,
            train_rows_per_list: 64,
            iterations: 10,
            seed: 0,
        }
    }
}

impl IvfConfig {
    /// `round(2 sqrt(rows))`, at least 1 and at most `rows`: lists of about `sqrt(rows) / 2`
    /// rows, so a probe of `nprobe` lists scans about `nprobe sqrt(rows) / 2` rows.
    pub fn default_lists(rows: usize) -> usize {
        ((2.0 * (rows as f64).sqrt()).round() as usize).clamp(1, rows.max(1))
    }
}

/// How an [`IvfIndex`] searches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct IvfParams {
    /// Lists scanned per query (clamped to the index's list count).
    pub nprobe: usize,
}

impl Default for IvfParams {
    /// 32 lists: recall@1 1.000 of exact on the grown benchmark sets of 10^5-10^7 rows, at
    /// 0.5 ms (10^6) to 2.4 ms (10^7) per single query on a 2-core AVX2 machine
    /// (`cargo xtask bench-approximate`; the closing note of issue #17's ninth session).
    fn default() -> Self {
        IvfParams { nprobe: 32 }
    }
}

/// Stages of [`IvfIndex::build`], reported to its progress callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IvfStage {
    /// k-means iteration `done` of `of` finished.
    Train {
        /// Iterations done.
        done: usize,
        /// Iterations in all.
        of: usize,
    },
    /// `done` of `of` rows assigned to their lists.
    Assign {
        /// Rows done.
        done: usize,
        /// Rows in all.
        of: usize,
    },
    /// The screening copy of the lists is being built.
    Quantise,
}

/// An inverted-file index over the rows of a descriptor matrix (see the module docs). It
/// does not hold the f32 rows: searches take the matrix it was built from.
#[derive(Clone)]
pub struct IvfIndex {
    dim: usize,
    rows: usize,
    config: IvfConfig,
    /// `[lists, dim]`.
    centroids: Vec<f32>,
    /// `||c||^2` per list.
    centroid_norms: Vec<f32>,
    /// `[lists + 1]`: list `l` holds positions `offsets[l]..offsets[l + 1]`.
    offsets: Vec<u64>,
    /// `[rows]`: the database row at each position.
    ids: crate::quant::Store<u32>,
    /// The screening copy of the rows in position order.
    quant: QuantRows,
    /// [`fingerprint`] of the matrix it was built from.
    fingerprint: u64,
}

impl std::fmt::Debug for IvfIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IvfIndex")
            .field("dim", &self.dim)
            .field("rows", &self.rows)
            .field("lists", &self.lists())
            .finish()
    }
}

/// Rows assigned per progress report of a build.
const ASSIGN_CHUNK_ROWS: usize = 1 << 18;

/// A cheap fingerprint of a `[rows, dim]` matrix: FNV-1a over the shape and the bytes of 65
/// rows spread over it (the first, the last, 63 between). It tells a rebuilt or appended
/// database from the one an index was built from without reading the whole file.
pub fn fingerprint(data: &[f32], dim: usize) -> u64 {
    let rows = data.len().checked_div(dim).unwrap_or(0);
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(&(rows as u64).to_le_bytes());
    eat(&(dim as u64).to_le_bytes());
    if rows > 0 {
        for i in 0..=64usize {
            let r = i * (rows - 1) / 64;
            eat(bytemuck::cast_slice(&data[r * dim..(r + 1) * dim]));
        }
    }
    h
}

impl IvfIndex {
    /// Builds the index of `rows` (`[n, dim]`, finite; `n >= 1`) with `config`, reporting
    /// progress through `progress`.
    pub fn build(
        rows: &Descriptors,
        config: &IvfConfig,
        progress: &mut dyn FnMut(IvfStage),
    ) -> Result<Self, IndexError> {
        let (n, dim) = (rows.rows(), rows.dim());
        let data = rows.as_slice();
        if n == 0 || dim == 0 {
            return Err(IndexError::InvalidSearch(
                "an approximate index needs at least one row of dimension >= 1".into(),
            ));
        }
        if n > u32::MAX as usize {
            return Err(IndexError::InvalidSearch(format!(
                "{n} rows: the approximate index holds at most {} rows",
                u32::MAX
            )));
        }
        let lists = config.lists.unwrap_or_else(|| IvfConfig::default_lists(n));
        if lists == 0 || lists > n || config.iterations == 0 || config.train_rows_per_list == 0 {
            return Err(IndexError::InvalidSearch(format!(
                "approximate index: lists {lists} must be in 1..={n} (the rows), iterations {} \
                 and train rows per list {} at least 1",
                config.iterations, config.train_rows_per_list
            )));
        }
        let iterations = config.iterations;
        let centroids = kmeans::train(
            data,
            dim,
            lists,
            lists.saturating_mul(config.train_rows_per_list),
            iterations,
            config.seed,
            &mut |done| {
                progress(IvfStage::Train {
                    done,
                    of: iterations,
                })
            },
        );
        let centroid_norms = kmeans::norms(&centroids, dim);
        let mut owner = vec![0u32; n];
        for (c, out) in owner.chunks_mut(ASSIGN_CHUNK_ROWS).enumerate() {
            let start = c * ASSIGN_CHUNK_ROWS;
            let block = &data[start * dim..(start + out.len()) * dim];
            kmeans::assign(block, dim, &centroids, &centroid_norms, out);
            progress(IvfStage::Assign {
                done: start + out.len(),
                of: n,
            });
        }
        // Counting sort: positions list by list, rows ascending inside a list.
        let mut offsets = vec![0u64; lists + 1];
        for &o in &owner {
            offsets[o as usize + 1] += 1;
        }
        for l in 0..lists {
            offsets[l + 1] += offsets[l];
        }
        let mut next: Vec<u64> = offsets[..lists].to_vec();
        let mut ids = vec![0u32; n];
        for (row, &o) in owner.iter().enumerate() {
            let slot = &mut next[o as usize];
            ids[*slot as usize] = row as u32;
            *slot += 1;
        }
        drop(owner);
        progress(IvfStage::Quantise);
        let quant = QuantRows::build_gathered(data, dim, &ids);
        Ok(IvfIndex {
            dim,
            rows: n,
            config: IvfConfig {
                lists: Some(lists),
                ..config.clone()
            },
            centroids,
            centroid_norms,
            offsets,
            ids: crate::quant::Store::Owned(ids),
            quant,
            fingerprint: fingerprint(data, dim),
        })
    }

    /// Rows indexed.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// Whether no row is indexed (never, for a built index).
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of lists.
    pub fn lists(&self) -> usize {
        self.centroid_norms.len()
    }

    /// The config it was built with (`lists` filled in).
    pub fn config(&self) -> &IvfConfig {
        &self.config
    }

    /// Rows per list, in list order.
    pub fn list_sizes(&self) -> Vec<usize> {
        self.offsets
            .windows(2)
            .map(|w| (w[1] - w[0]) as usize)
            .collect()
    }

    /// Bytes the index holds (or maps) besides the database's own f32 rows.
    pub fn bytes(&self) -> usize {
        self.quant.bytes() + self.ids.len() * 4 + self.centroids.len() * 4 + self.offsets.len() * 8
    }

    /// A `StaleIndex` error unless `rows` has the shape this index was built for.
    fn check_shape(&self, rows: &Descriptors, context: &str) -> Result<(), IndexError> {
        if rows.rows() != self.rows || rows.dim() != self.dim {
            return Err(IndexError::StaleIndex {
                context: context.into(),
                message: format!(
                    "built for {} rows of dimension {}, the database has {} rows of dimension {}",
                    self.rows,
                    self.dim,
                    rows.rows(),
                    rows.dim()
                ),
            });
        }
        Ok(())
    }

    /// Checks that `rows` is the matrix this index was built from (shape and fingerprint).
    pub fn check_rows(&self, rows: &Descriptors, context: &str) -> Result<(), IndexError> {
        self.check_shape(rows, context)?;
        if fingerprint(rows.as_slice(), rows.dim()) != self.fingerprint {
            return Err(IndexError::StaleIndex {
                context: context.into(),
                message: "built from other descriptors than the database's (the rows changed)"
                    .into(),
            });
        }
        Ok(())
    }

    /// The `nprobe` lists nearest to `q` (by centroid distance `||c||^2 - 2 q.c` in f32, ties
    /// to the lower list).
    fn probe(&self, q: &[f32], nprobe: usize) -> Vec<usize> {
        let keys: Vec<f32> = self
            .centroids
            .chunks_exact(self.dim)
            .zip(&self.centroid_norms)
            .map(|(c, &cn)| cn - 2.0 * dot_lanes(c, q))
            .collect();
        nearest_lists(&keys, nprobe)
    }

    /// [`IvfIndex::probe`] of every query of `queries` (`[m, dim]`), the dot products of a block
    /// of queries with every centroid in one matrix product.
    fn probe_all(&self, queries: &[f32], nprobe: usize) -> Vec<Vec<usize>> {
        const BLOCK: usize = 64;
        let lists = self.lists();
        queries
            .par_chunks(BLOCK * self.dim)
            .flat_map_iter(|block| {
                let m = block.len() / self.dim;
                let mut dots = vec![0f32; m * lists];
                crate::gemm_search::gram(block, &self.centroids, self.dim, &mut dots);
                let out: Vec<Vec<usize>> = dots
                    .chunks_exact(lists)
                    .map(|d| {
                        let keys: Vec<f32> = d
                            .iter()
                            .zip(&self.centroid_norms)
                            .map(|(&dot, &cn)| cn - 2.0 * dot)
                            .collect();
                        nearest_lists(&keys, nprobe)
                    })
                    .collect();
                out
            })
            .collect()
    }

    /// The group ranges of `lists`.
    fn group_ranges(&self, lists: &[usize]) -> Vec<Range<usize>> {
        lists
            .iter()
            .map(|&l| {
                let (a, b) = (self.offsets[l] as usize, self.offsets[l + 1] as usize);
                a / GROUP..b.div_ceil(GROUP)
            })
            .filter(|g| !g.is_empty())
            .collect()
    }

    /// The `k` nearest rows of every query row (`queries`: `[m, dim]`, finite) among the lists
    /// each probes, with exact distances, sorted by (distance, index); `rows` must be the matrix
    /// the index was built from ([`IvfIndex::check_rows`]; the caller checks it once, e.g.
    /// when the index is opened). A single query splits its lists across the cores.
    pub fn search(
        &self,
        rows: &Descriptors,
        queries: &Descriptors,
        k: usize,
        params: IvfParams,
    ) -> Result<Vec<Vec<Neighbour>>, IndexError> {
        self.check_shape(rows, "approximate search")?;
        if queries.dim() != self.dim && !queries.is_empty() {
            return Err(IndexError::DimensionMismatch {
                context: "query vs approximate index".into(),
                expected: self.dim,
                found: queries.dim(),
            });
        }
        Ok(self.search_with(
            rows.as_slice(),
            queries.as_slice(),
            k,
            params,
            Kernel::detect(),
        ))
    }

    pub(crate) fn search_with(
        &self,
        data: &[f32],
        queries: &[f32],
        k: usize,
        params: IvfParams,
        kernel: Kernel,
    ) -> Vec<Vec<Neighbour>> {
        let dim = self.dim;
        let m = queries.len() / dim;
        let one = |q: &[f32], lists: &[usize]| {
            crate::screen::search_groups(
                &self.quant,
                &self.ids,
                data,
                q,
                &self.group_ranges(lists),
                k,
                kernel,
            )
        };
        if m == 1 {
            let q = &queries[..dim];
            let mut lists = self.probe(q, params.nprobe);
            lists.sort_unstable();
            let parts = rayon::current_num_threads().clamp(1, lists.len().max(1));
            let per = lists.len().div_ceil(parts).max(1);
            // Each part's exact top k holds the part's share of the overall top k; lists are
            // disjoint, but two parts may share a straddling group, so rows are deduplicated.
            let mut all: Vec<Neighbour> = lists
                .par_chunks(per)
                .flat_map_iter(|part| one(q, part))
                .collect();
            all.sort_unstable_by_key(|n| n.index);
            all.dedup_by_key(|n| n.index);
            return vec![finish(all, k)];
        }
        let probes = self.probe_all(queries, params.nprobe);
        queries
            .par_chunks_exact(dim)
            .zip(probes.par_iter())
            .map(|(q, lists)| one(q, lists))
            .collect()
    }
}

/// `q . c` with eight independent partial sums (so the compiler vectorises it; the order is
/// fixed, so the result does not depend on the CPU).
fn dot_lanes(c: &[f32], q: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (cc, qc) = (c.chunks_exact(8), q.chunks_exact(8));
    let tail: f32 = cc
        .remainder()
        .iter()
        .zip(qc.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in cc.zip(qc) {
        for i in 0..8 {
            acc[i] += a[i] * b[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// The `nprobe` smallest keys' lists (ties to the lower list), at least one.
fn nearest_lists(keys: &[f32], nprobe: usize) -> Vec<usize> {
    let mut order: Vec<(f32, usize)> = keys.iter().copied().zip(0..).collect();
    let p = nprobe.clamp(1, order.len().max(1));
    let cmp = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if p < order.len() {
        order.select_nth_unstable_by(p - 1, cmp);
        order.truncate(p);
    }
    order.into_iter().map(|(_, l)| l).collect()
}

#[cfg(test)]
mod tests;
