//! Large descriptor sets for benchmarks, grown from real ones ([`grow_npy`]): the base rows
//! (descriptors of real clouds from a real model) first, then new rows, each a point on the
//! segment from a base row to one of its `neighbours` nearest base rows (a place between two
//! neighbouring places) plus isotropic Gaussian noise, renormalised when the base rows are unit
//! vectors. The noise follows the base set's nearest-neighbour distances where the row is made:
//! per dimension `sigma = m / sqrt(2 dim)`, `m` the nearest-neighbour distance of the two base
//! rows interpolated like the row, so two new rows near the same spot are about as far apart
//! as neighbouring base places there are, and a grown set keeps the base set's spread of
//! nearest-neighbour distances (dense and sparse regions) instead of collapsing onto the base
//! rows.
//!
//! Deterministic: rows are made in chunks of [`GROW_CHUNK_ROWS`], chunk `c` from a ChaCha8 stream
//! `c` of `seed`, so the file is the same for any thread count. Written as an `<f4` npy,
//! streamed in chunks (memory is bounded by the base set and a few chunks, not by `rows`) to a
//! temporary file renamed at the end.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::npy::header_bytes;
use crate::{Descriptors, IndexError};

/// Rows per deterministic chunk.
pub const GROW_CHUNK_ROWS: usize = 4096;

/// How to grow a set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrowConfig {
    /// Rows of the grown set (at least the base's).
    pub rows: usize,
    /// Each new row lies between a base row and one of this many nearest base rows.
    pub neighbours: usize,
    /// The seed of every random choice.
    pub seed: u64,
}

/// What [`grow_npy`] measured and used.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GrowReport {
    /// Rows written.
    pub rows: usize,
    /// Base rows (the first rows of the file).
    pub base_rows: usize,
    /// Descriptor dimension.
    pub dim: usize,
    /// Whether the base rows are unit vectors (then every new row is renormalised).
    pub unit_norm: bool,
    /// The base set's nearest-neighbour distances: 10th, 50th and 90th percentiles.
    pub base_nn_quantiles: [f64; 3],
    /// The per-dimension noise standard deviation at the base set's median nearest-neighbour
    /// distance (each row's is scaled by the distance where it is made).
    pub noise_sigma: f64,
}

/// The distance from each row to its nearest other row (exact).
pub fn nearest_other_distances(rows: &Descriptors) -> Vec<f64> {
    let k = 2.min(rows.rows());
    crate::exact::search(rows.as_slice(), rows.as_slice(), rows.dim(), k)
        .iter()
        .enumerate()
        .map(|(i, hits)| {
            hits.iter()
                .find(|h| h.index != i)
                .map_or(f64::NAN, |h| h.distance())
        })
        .collect()
}

/// The 10th, 50th and 90th percentiles of `values` (NaN-free, nearest rank).
pub fn deciles_10_50_90(values: &[f64]) -> [f64; 3] {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return [f64::NAN; 3];
    }
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    [at(0.1), at(0.5), at(0.9)]
}

/// Grows `base` to `cfg.rows` rows and writes them to `path` as an `<f4` npy (see the module
/// docs); `progress` gets the rows written so far.
pub fn grow_npy(
    base: &Descriptors,
    cfg: &GrowConfig,
    path: &Path,
    progress: &mut dyn FnMut(usize),
) -> Result<GrowReport, IndexError> {
    let (n, dim) = (base.rows(), base.dim());
    if n < 2 || dim == 0 {
        return Err(IndexError::InvalidSearch(format!(
            "growing needs at least 2 base rows of dimension > 0, got {n} x {dim}"
        )));
    }
    if cfg.rows < n {
        return Err(IndexError::InvalidSearch(format!(
            "{} rows asked for, fewer than the {n} base rows",
            cfg.rows
        )));
    }
    if cfg.neighbours == 0 {
        return Err(IndexError::InvalidSearch(
            "neighbours must be at least 1".into(),
        ));
    }
    let k = cfg.neighbours.min(n - 1);
    // Each base row's k nearest other rows (self dropped; duplicates count as neighbours).
    let knn: Vec<Vec<usize>> = crate::exact::search(base.as_slice(), base.as_slice(), dim, k + 1)
        .into_iter()
        .enumerate()
        .map(|(i, hits)| {
            hits.into_iter()
                .map(|h| h.index)
                .filter(|&j| j != i)
                .take(k)
                .collect()
        })
        .collect();
    let nn = nearest_other_distances(base);
    let quantiles = deciles_10_50_90(&nn);
    // Duplicated base rows have no spread of their own: the median stands in.
    let nn: Vec<f64> = nn
        .iter()
        .map(|&d| {
            if d > 0.0 && d.is_finite() {
                d
            } else {
                quantiles[1]
            }
        })
        .collect();
    let noise_per_distance = 1.0 / (2.0 * dim as f64).sqrt();
    let unit_norm = (0..n).all(|i| {
        let norm: f64 = base
            .row(i)
            .iter()
            .map(|&x| f64::from(x).powi(2))
            .sum::<f64>()
            .sqrt();
        (norm - 1.0).abs() < 1e-3
    });
    let new_rows = cfg.rows - n;
    let chunks = new_rows.div_ceil(GROW_CHUNK_ROWS);
    let make_chunk = |c: usize| -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        rng.set_stream(c as u64);
        let rows = GROW_CHUNK_ROWS.min(new_rows - c * GROW_CHUNK_ROWS);
        let mut out = Vec::with_capacity(rows * dim);
        let mut row = vec![0f64; dim];
        for _ in 0..rows {
            let i = rng.random_range(0..n);
            let j = knn[i][rng.random_range(0..knn[i].len())];
            let t: f64 = rng.random();
            let sigma = ((1.0 - t) * nn[i] + t * nn[j]) * noise_per_distance;
            let (a, b) = (base.row(i), base.row(j));
            for (d, r) in row.iter_mut().enumerate() {
                let e: f64 = rng.sample(StandardNormal);
                *r = f64::from(a[d]) + t * (f64::from(b[d]) - f64::from(a[d])) + sigma * e;
            }
            let scale = if unit_norm {
                1.0 / row.iter().map(|x| x * x).sum::<f64>().sqrt()
            } else {
                1.0
            };
            out.extend(row.iter().map(|&x| (x * scale) as f32));
        }
        out
    };
    ndt_fs::write_with(path, |w| {
        w.write_all(&header_bytes("<f4", cfg.rows, dim))?;
        for x in base.as_slice() {
            w.write_all(&x.to_le_bytes())?;
        }
        let mut done = n;
        progress(done);
        // A few chunks per thread at a time: bounded memory, written in chunk order.
        let batch = 4 * rayon::current_num_threads().max(1);
        for first in (0..chunks).step_by(batch) {
            let made: Vec<Vec<f32>> = (first..(first + batch).min(chunks))
                .into_par_iter()
                .map(make_chunk)
                .collect();
            for chunk in made {
                let mut bytes = Vec::with_capacity(chunk.len() * 4);
                for x in &chunk {
                    bytes.extend_from_slice(&x.to_le_bytes());
                }
                w.write_all(&bytes)?;
                done += chunk.len() / dim;
                progress(done);
            }
        }
        Ok(())
    })?;
    Ok(GrowReport {
        rows: cfg.rows,
        base_rows: n,
        dim,
        unit_norm,
        base_nn_quantiles: quantiles,
        noise_sigma: quantiles[1] * noise_per_distance,
    })
}
