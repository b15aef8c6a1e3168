//! Fused CPU ops with a backward, for train-mode forwards: bias (+ ReLU), BatchNorm with batch
//! statistics (+ ReLU), LayerNorm, and the T-Net's 1x1 convolution followed by the max over cells.
//!
//! candle composes each of these from several elementwise ops and strided reductions, each
//! allocating a full-size tensor, and its backward adds as many again (e.g. a broadcast bias's
//! gradient is a slow column reduction). Here each is one pass forward and one or two passes
//! backward over row-major `[rows, channels]` data. The T-Net op never materialises its
//! `[batch * n_cells, 1024]` product and its backward only touches the arg-max rows.
//!
//! Invariants: inputs are f32 on the CPU (callers fall back to the candle composition on other
//! devices); every reduction uses a fixed chunking of rows and adds the chunks' partial sums in
//! order, so results do not depend on the number of threads.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, Layout, Result, Tensor, bail};
use rayon::prelude::*;

/// Rows per reduction chunk (fixed: the results do not depend on the thread count).
const ROW_CHUNK: usize = 256;
/// Output channels per T-Net task (one gemm of `[n_cells, in] x [in, COL_BLOCK]`).
const COL_BLOCK: usize = 128;

/// The contiguous f32 data of an op input.
fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!("{what} must be contiguous"),
    }
}

/// Copies the values of a (any-layout) CPU tensor out, row-major.
fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// Column sums `[k, cols]` over `rows` rows: `add_row(r, acc)` adds row `r`'s `k` values per
/// column into `acc` (`[k * cols]`, f32 within a chunk of [`ROW_CHUNK`] rows); the chunks are
/// added in order in f64.
fn col_reduce(
    rows: usize,
    cols: usize,
    k: usize,
    add_row: impl Fn(usize, &mut [f32]) + Sync,
) -> Vec<f64> {
    let chunks = rows.div_ceil(ROW_CHUNK);
    let partial: Vec<Vec<f32>> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut acc = vec![0f32; k * cols];
            for r in c * ROW_CHUNK..((c + 1) * ROW_CHUNK).min(rows) {
                add_row(r, &mut acc);
            }
            acc
        })
        .collect();
    let mut total = vec![0f64; k * cols];
    for p in &partial {
        for (t, v) in total.iter_mut().zip(p) {
            *t += f64::from(*v);
        }
    }
    total
}

/// `rows x cols` output filled row-chunk-parallel by `fill(r, out_row)`.
fn map_rows(rows: usize, cols: usize, fill: impl Fn(usize, &mut [f32]) + Sync) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    if cols == 0 {
        return out;
    }
    out.par_chunks_mut(ROW_CHUNK * cols)
        .enumerate()
        .for_each(|(c, chunk)| {
            for (i, row) in chunk.chunks_mut(cols).enumerate() {
                fill(c * ROW_CHUNK + i, row);
            }
        });
    out
}

fn dims2(l: &Layout, what: &str) -> Result<(usize, usize)> {
    match l.dims() {
        [r, c] => Ok((*r, *c)),
        d => bail!("{what} must be [rows, channels], got {d:?}"),
    }
}

fn check_vec(l: &Layout, cols: usize, what: &str) -> Result<()> {
    if l.dims() != [cols] {
        bail!("{what} must be [{cols}], got {:?}", l.dims());
    }
    Ok(())
}

/// What the forward of a fused op saves for its backward (set by `cpu_fwd`, read by `bwd`).
pub(crate) struct Saved<T>(Mutex<Option<Arc<Vec<T>>>>);

impl<T> Saved<T> {
    /// Nothing saved yet.
    pub(crate) fn empty() -> Self {
        Self(Mutex::new(None))
    }

    /// Keeps the forward's `values` for the backward.
    pub(crate) fn store(&self, values: Vec<T>) {
        if let Ok(mut slot) = self.0.lock() {
            *slot = Some(Arc::new(values));
        }
    }

    /// The saved values; an error naming `op` and `what` when the forward saved none.
    pub(crate) fn load(&self, op: &str, what: &str) -> Result<Arc<Vec<T>>> {
        let saved = match self.0.lock() {
            Ok(slot) => slot.clone(),
            Err(_) => None,
        };
        match saved {
            Some(v) => Ok(v),
            None => bail!("{op} backward: the forward's {what} are missing"),
        }
    }
}

/// The gradients of a per-channel affine `y = xhat * w + b` over `[rows, cols]`: `(dw, db)` =
/// column sums of `g * xhat` and of `g`, where `xhat(r, c)` recomputes the normalised input.
fn affine_grads(
    rows: usize,
    cols: usize,
    g: &[f32],
    xhat: impl Fn(usize, usize) -> f32 + Sync,
) -> (Vec<f32>, Vec<f32>) {
    let sums = col_reduce(rows, cols, 2, |r, acc| {
        let gr = &g[r * cols..(r + 1) * cols];
        let (sg, sgx) = acc.split_at_mut(cols);
        for c in 0..cols {
            sg[c] += gr[c];
            sgx[c] += gr[c] * xhat(r, c);
        }
    });
    let dw = sums[cols..].iter().map(|&s| s as f32).collect();
    let db = sums[..cols].iter().map(|&s| s as f32).collect();
    (dw, db)
}

mod bias;
mod linear_max;
mod norm;
#[cfg(test)]
mod tests;

pub(crate) use bias::bias_act;
pub(crate) use linear_max::linear_max;
pub(crate) use norm::{batch_norm_train, layer_norm_train};
