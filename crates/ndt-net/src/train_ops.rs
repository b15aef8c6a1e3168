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

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Device, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use crate::fused::with_cpu_slice;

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

/// What the forward of a fused op saves for its backward.
type Saved<T> = Mutex<Option<Arc<Vec<T>>>>;

/// A train-mode BatchNorm's output `[rows, C]` with the batch mean and biased variance `[C]`.
pub(crate) type BatchNormOutput = (Tensor, Vec<f32>, Vec<f32>);

/// `act(y + b)` on `[rows, C]` with `b: [C]`.
struct BiasAct {
    relu: bool,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "ndt-bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = dims2(l1, "bias_act input")?;
        check_vec(l2, cols, "bias_act bias")?;
        let (y, b) = (contiguous(s1, l1, "y")?, contiguous(s2, l2, "b")?);
        let relu = self.relu;
        let out = map_rows(rows, cols, |r, o| {
            for ((o, &v), &bv) in o.iter_mut().zip(&y[r * cols..(r + 1) * cols]).zip(b) {
                let s = v + bv;
                *o = if relu && s < 0.0 { 0.0 } else { s };
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((rows, cols))))
    }

    fn bwd(
        &self,
        _y: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, cols) = grad.dims2()?;
        let g = values(grad)?;
        let dy = if self.relu {
            let out = values(res)?;
            let masked: Vec<f32> = g
                .iter()
                .zip(&out)
                .map(|(&g, &o)| if o > 0.0 { g } else { 0.0 })
                .collect();
            masked
        } else {
            g
        };
        let db = col_reduce(rows, cols, 1, |r, acc| {
            for (a, &v) in acc.iter_mut().zip(&dy[r * cols..(r + 1) * cols]) {
                *a += v;
            }
        });
        let db: Vec<f32> = db.iter().map(|&v| v as f32).collect();
        let dev = grad.device();
        Ok((
            Some(Tensor::from_vec(dy, (rows, cols), dev)?),
            Some(Tensor::from_vec(db, cols, b.device())?),
        ))
    }
}

/// `act(y + b)` (act = ReLU when `relu`) for `y: [rows, C]`, `b: [C]`, with a backward whose
/// bias gradient is one column sum. Other devices: the candle composition.
pub(crate) fn bias_act(y: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
    if !matches!(y.device(), Device::Cpu) || y.rank() != 2 {
        let s = y.broadcast_add(b)?;
        return if relu { s.relu() } else { Ok(s) };
    }
    y.contiguous()?
        .apply_op2(&b.contiguous()?, BiasAct { relu })
}

/// BatchNorm with the batch's statistics (+ ReLU): `act((x - mean) * inv_std * w + b)`.
struct BnTrain {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    relu: bool,
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "ndt-batch-norm-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = dims2(l1, "batch_norm input")?;
        check_vec(l2, cols, "batch_norm weight")?;
        check_vec(l3, cols, "batch_norm bias")?;
        let x = contiguous(s1, l1, "x")?;
        let (w, b) = (contiguous(s2, l2, "w")?, contiguous(s3, l3, "b")?);
        let scale: Vec<f32> = self.inv_std.iter().zip(w).map(|(s, w)| s * w).collect();
        let shift: Vec<f32> = (0..cols).map(|c| b[c] - self.mean[c] * scale[c]).collect();
        let relu = self.relu;
        let out = map_rows(rows, cols, |r, o| {
            let xr = &x[r * cols..(r + 1) * cols];
            for c in 0..cols {
                let v = xr[c].mul_add(scale[c], shift[c]);
                o[c] = if relu && v < 0.0 { 0.0 } else { v };
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((rows, cols))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (rows, cols) = x.dims2()?;
        let (xs, ws, mut g) = (values(x)?, values(w)?, values(grad)?);
        if self.relu {
            let out = values(res)?;
            for (g, o) in g.iter_mut().zip(&out) {
                if *o <= 0.0 {
                    *g = 0.0;
                }
            }
        }
        let (mean, inv_std) = (&self.mean, &self.inv_std);
        // sums[c] = sum_r g, sums[cols + c] = sum_r g * xhat.
        let sums = col_reduce(rows, cols, 2, |r, acc| {
            let (xr, gr) = (&xs[r * cols..(r + 1) * cols], &g[r * cols..(r + 1) * cols]);
            let (sg, sgx) = acc.split_at_mut(cols);
            for c in 0..cols {
                sg[c] += gr[c];
                sgx[c] += gr[c] * (xr[c] - mean[c]) * inv_std[c];
            }
        });
        let n = rows as f64;
        let mean_g: Vec<f32> = sums[..cols].iter().map(|&s| (s / n) as f32).collect();
        let mean_gx: Vec<f32> = sums[cols..].iter().map(|&s| (s / n) as f32).collect();
        let k: Vec<f32> = (0..cols).map(|c| ws[c] * inv_std[c]).collect();
        let dx = map_rows(rows, cols, |r, o| {
            let (xr, gr) = (&xs[r * cols..(r + 1) * cols], &g[r * cols..(r + 1) * cols]);
            for c in 0..cols {
                let xhat = (xr[c] - mean[c]) * inv_std[c];
                o[c] = k[c] * (gr[c] - mean_g[c] - xhat * mean_gx[c]);
            }
        });
        let dw: Vec<f32> = sums[cols..].iter().map(|&s| s as f32).collect();
        let db: Vec<f32> = sums[..cols].iter().map(|&s| s as f32).collect();
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (rows, cols), dev)?),
            Some(Tensor::from_vec(dw, cols, dev)?),
            Some(Tensor::from_vec(db, cols, dev)?),
        ))
    }
}

/// Train-mode BatchNorm (+ ReLU) of `x: [rows, C]` on the CPU: returns the output and the batch
/// mean and biased variance `[C]` (for the running statistics), or `None` on other devices or
/// ranks (the caller composes it from candle ops).
pub(crate) fn batch_norm_train(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<Option<BatchNormOutput>> {
    if !matches!(x.device(), Device::Cpu) || x.rank() != 2 {
        return Ok(None);
    }
    let x = x.contiguous()?;
    let (rows, cols) = x.dims2()?;
    if rows == 0 {
        bail!("batch_norm: no rows to take statistics from");
    }
    let (mean, var) = with_cpu_slice(&x, |xs| {
        let xs = &xs[..rows * cols];
        let sums = col_reduce(rows, cols, 1, |r, acc| {
            for (a, &v) in acc.iter_mut().zip(&xs[r * cols..(r + 1) * cols]) {
                *a += v;
            }
        });
        let mean: Vec<f32> = sums.iter().map(|&s| (s / rows as f64) as f32).collect();
        let sq = col_reduce(rows, cols, 1, |r, acc| {
            for ((a, &v), &m) in acc.iter_mut().zip(&xs[r * cols..(r + 1) * cols]).zip(&mean) {
                let d = v - m;
                *a += d * d;
            }
        });
        let var: Vec<f32> = sq.iter().map(|&s| (s / rows as f64) as f32).collect();
        (mean, var)
    })?;
    let inv_std: Vec<f32> = var
        .iter()
        .map(|&v| (1.0 / (f64::from(v) + eps).sqrt()) as f32)
        .collect();
    let op = BnTrain {
        mean: mean.clone(),
        inv_std,
        relu,
    };
    let y = x.apply_op3(&w.contiguous()?, &b.contiguous()?, op)?;
    Ok(Some((y, mean, var)))
}

/// LayerNorm over the channels of each row of `[rows, C]`.
struct LnTrain {
    eps: f64,
    /// Per-row (mean, 1 / std) saved by the forward for the backward.
    stats: Saved<(f32, f32)>,
}

impl CustomOp3 for LnTrain {
    fn name(&self) -> &'static str {
        "ndt-layer-norm-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = dims2(l1, "layer_norm input")?;
        check_vec(l2, cols, "layer_norm weight")?;
        check_vec(l3, cols, "layer_norm bias")?;
        let x = contiguous(s1, l1, "x")?;
        let (w, b) = (contiguous(s2, l2, "w")?, contiguous(s3, l3, "b")?);
        let stats: Vec<(f32, f32)> = (0..rows)
            .into_par_iter()
            .with_min_len(ROW_CHUNK)
            .map(|r| {
                let xr = &x[r * cols..(r + 1) * cols];
                let mean = xr.iter().map(|&v| f64::from(v)).sum::<f64>() / cols as f64;
                let var = xr
                    .iter()
                    .map(|&v| (f64::from(v) - mean).powi(2))
                    .sum::<f64>()
                    / cols as f64;
                (mean as f32, (1.0 / (var + self.eps).sqrt()) as f32)
            })
            .collect();
        let out = map_rows(rows, cols, |r, o| {
            let (mean, inv) = stats[r];
            for (c, o) in o.iter_mut().enumerate() {
                *o = (x[r * cols + c] - mean) * inv * w[c] + b[c];
            }
        });
        if let Ok(mut slot) = self.stats.lock() {
            *slot = Some(Arc::new(stats));
        }
        Ok((CpuStorage::F32(out), Shape::from((rows, cols))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let stats = match self.stats.lock() {
            Ok(slot) => slot.clone(),
            Err(_) => None,
        };
        let Some(stats) = stats else {
            bail!("layer_norm backward: the forward's row statistics are missing");
        };
        let (rows, cols) = x.dims2()?;
        let (xs, ws, g) = (values(x)?, values(w)?, values(grad)?);
        let dx = map_rows(rows, cols, |r, o| {
            let (mean, inv) = stats[r];
            let (xr, gr) = (&xs[r * cols..(r + 1) * cols], &g[r * cols..(r + 1) * cols]);
            let (mut m1, mut m2) = (0f32, 0f32);
            for c in 0..cols {
                let gh = gr[c] * ws[c];
                m1 += gh;
                m2 += gh * (xr[c] - mean) * inv;
            }
            let (m1, m2) = (m1 / cols as f32, m2 / cols as f32);
            for c in 0..cols {
                let xhat = (xr[c] - mean) * inv;
                o[c] = inv * (gr[c] * ws[c] - m1 - xhat * m2);
            }
        });
        let sums = col_reduce(rows, cols, 2, |r, acc| {
            let (mean, inv) = stats[r];
            let (xr, gr) = (&xs[r * cols..(r + 1) * cols], &g[r * cols..(r + 1) * cols]);
            let (sg, sgx) = acc.split_at_mut(cols);
            for c in 0..cols {
                sg[c] += gr[c];
                sgx[c] += gr[c] * (xr[c] - mean) * inv;
            }
        });
        let dw: Vec<f32> = sums[cols..].iter().map(|&s| s as f32).collect();
        let db: Vec<f32> = sums[..cols].iter().map(|&s| s as f32).collect();
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (rows, cols), dev)?),
            Some(Tensor::from_vec(dw, cols, dev)?),
            Some(Tensor::from_vec(db, cols, dev)?),
        ))
    }
}

/// Train-mode LayerNorm over the last dim of `x: [rows, C]` with a backward (CPU), or `None`
/// on other devices or ranks.
pub(crate) fn layer_norm_train(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    eps: f64,
) -> Result<Option<Tensor>> {
    if !matches!(x.device(), Device::Cpu) || x.rank() != 2 {
        return Ok(None);
    }
    let op = LnTrain {
        eps,
        stats: Mutex::new(None),
    };
    Ok(Some(x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        op,
    )?))
}

/// `max over the n cells of each cloud of h . w^T`: `h: [batch * n, in]`, `w: [out, in]` ->
/// `[batch, out]`, with the arg-max rows kept for the backward.
struct LinearMax {
    n: usize,
    /// `[batch, out]` row (within its cloud) of each maximum, saved by the forward.
    argmax: Saved<u32>,
}

impl CustomOp2 for LinearMax {
    fn name(&self) -> &'static str {
        "ndt-linear-max"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, inp) = dims2(l1, "linear_max input")?;
        let (out, inp2) = dims2(l2, "linear_max weight")?;
        let n = self.n;
        if inp != inp2 || n == 0 || !rows.is_multiple_of(n) || n > u32::MAX as usize {
            bail!(
                "linear_max: input {:?}, weight {:?}, {n} cells per cloud",
                l1.dims(),
                l2.dims()
            );
        }
        let (h, w) = (contiguous(s1, l1, "h")?, contiguous(s2, l2, "w")?);
        let batch = rows / n;
        let blocks = out.div_ceil(COL_BLOCK);
        // One task per (cloud, column block): gemm into a scratch block, then max down columns.
        let parts: Vec<(Vec<f32>, Vec<u32>)> = (0..batch * blocks)
            .into_par_iter()
            .map(|task| {
                let (cloud, blk) = (task / blocks, task % blocks);
                let o0 = blk * COL_BLOCK;
                let width = COL_BLOCK.min(out - o0);
                let mut prod = vec![0f32; n * width];
                let lhs = &h[cloud * n * inp..(cloud + 1) * n * inp];
                let rhs = &w[o0 * inp..(o0 + width) * inp];
                // SAFETY: `lhs` is [n, inp] row-major, `rhs` holds the `width` weight rows
                // [width, inp] read as the [inp, width] matrix (column stride inp, row stride
                // 1), `prod` is [n, width] row-major; the buffers do not overlap.
                unsafe {
                    gemm::gemm(
                        n,
                        width,
                        inp,
                        prod.as_mut_ptr(),
                        1,
                        width as isize,
                        false,
                        lhs.as_ptr(),
                        1,
                        inp as isize,
                        rhs.as_ptr(),
                        inp as isize,
                        1,
                        0.0f32,
                        1.0f32,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    )
                }
                let mut best = prod[..width].to_vec();
                let mut arg = vec![0u32; width];
                for (r, row) in prod.chunks(width).enumerate().skip(1) {
                    for c in 0..width {
                        if row[c] > best[c] {
                            best[c] = row[c];
                            arg[c] = r as u32;
                        }
                    }
                }
                (best, arg)
            })
            .collect();
        let mut maxima = vec![0f32; batch * out];
        let mut argmax = vec![0u32; batch * out];
        for (task, (best, arg)) in parts.into_iter().enumerate() {
            let (cloud, blk) = (task / blocks, task % blocks);
            let at = cloud * out + blk * COL_BLOCK;
            maxima[at..at + best.len()].copy_from_slice(&best);
            argmax[at..at + arg.len()].copy_from_slice(&arg);
        }
        if let Ok(mut slot) = self.argmax.lock() {
            *slot = Some(Arc::new(argmax));
        }
        Ok((CpuStorage::F32(maxima), Shape::from((batch, out))))
    }

    fn bwd(
        &self,
        h: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let argmax = match self.argmax.lock() {
            Ok(slot) => slot.clone(),
            Err(_) => None,
        };
        let Some(argmax) = argmax else {
            bail!("linear_max backward: the forward's arg-max rows are missing");
        };
        let (rows, inp) = h.dims2()?;
        let (out, _) = w.dims2()?;
        let n = self.n;
        let batch = rows / n;
        let (hs, ws, g) = (values(h)?, values(w)?, values(grad)?);
        // dh: only the arg-max rows of each cloud receive gradient (clouds are disjoint).
        let mut dh = vec![0f32; rows * inp];
        dh.par_chunks_mut(n * inp)
            .enumerate()
            .for_each(|(cloud, dhc)| {
                for o in 0..out {
                    let gv = g[cloud * out + o];
                    if gv == 0.0 {
                        continue;
                    }
                    let r = argmax[cloud * out + o] as usize;
                    let wr = &ws[o * inp..(o + 1) * inp];
                    for (d, &wv) in dhc[r * inp..(r + 1) * inp].iter_mut().zip(wr) {
                        *d += gv * wv;
                    }
                }
            });
        // dw[o] = sum over clouds of g[cloud, o] * h[arg-max row] (clouds added in order).
        let mut dw = vec![0f32; out * inp];
        dw.par_chunks_mut(inp).enumerate().for_each(|(o, dwr)| {
            for cloud in 0..batch {
                let gv = g[cloud * out + o];
                let r = cloud * n + argmax[cloud * out + o] as usize;
                for (d, &hv) in dwr.iter_mut().zip(&hs[r * inp..(r + 1) * inp]) {
                    *d += gv * hv;
                }
            }
        });
        let dev = h.device();
        Ok((
            Some(Tensor::from_vec(dh, (rows, inp), dev)?),
            Some(Tensor::from_vec(dw, (out, inp), dev)?),
        ))
    }
}

/// `max_n (h . w^T)` per cloud: `h: [batch * n, in]`, `w: [out, in]` (any trailing 1x1 dims
/// squeezed by the caller) -> `[batch, out]`; the CPU op never materialises the product, other
/// devices use the candle composition.
pub(crate) fn linear_max(h: &Tensor, w: &Tensor, n: usize) -> Result<Tensor> {
    if !matches!(h.device(), Device::Cpu) {
        let (rows, _) = h.dims2()?;
        let out = w.dim(0)?;
        return h.matmul(&w.t()?)?.reshape((rows / n, n, out))?.max(1);
    }
    let op = LinearMax {
        n,
        argmax: Mutex::new(None),
    };
    h.contiguous()?.apply_op2(&w.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// Max |a - b| relative to max |b|.
    fn rel(a: &Tensor, b: &Tensor) -> Result<f32> {
        let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let s = b.abs()?.max_all()?.to_scalar::<f32>()?.max(1e-12);
        Ok(d / s)
    }

    fn randn(shape: &[usize], seed: u64) -> Result<Tensor> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 4.0 - 2.0).collect();
        Tensor::from_vec(v, shape, &Device::Cpu)
    }

    /// Forward values and the gradients of a random linear functional of the output, fused vs
    /// composed, for inputs `vars`.
    fn compare(
        vars: &[Var],
        fused: impl Fn(&[Tensor]) -> Result<Tensor>,
        composed: impl Fn(&[Tensor]) -> Result<Tensor>,
        tol: f32,
    ) -> Result<()> {
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (yf, yc) = (fused(&ts)?, composed(&ts)?);
        assert_eq!(yf.dims(), yc.dims());
        assert!(rel(&yf, &yc)? < tol, "forward differs: {}", rel(&yf, &yc)?);
        let probe = randn(yf.dims(), 99)?;
        let gf = (&yf * &probe)?.sum_all()?.backward()?;
        let gc = (&yc * &probe)?.sum_all()?.backward()?;
        for (i, v) in vars.iter().enumerate() {
            let (a, b) = (
                gf.get(v.as_tensor()).expect("fused grad"),
                gc.get(v.as_tensor()).expect("composed grad"),
            );
            let r = rel(a, b)?;
            assert!(r < tol, "gradient of input {i} differs: {r}");
        }
        Ok(())
    }

    #[test]
    fn bias_act_matches_candle() -> Result<()> {
        for relu in [false, true] {
            let vars = [
                Var::from_tensor(&randn(&[600, 37], 1)?)?,
                Var::from_tensor(&randn(&[37], 2)?)?,
            ];
            compare(
                &vars,
                |t| bias_act(&t[0], &t[1], relu),
                |t| {
                    let s = t[0].broadcast_add(&t[1])?;
                    if relu { s.relu() } else { Ok(s) }
                },
                1e-5,
            )?;
        }
        Ok(())
    }

    #[test]
    fn batch_norm_matches_candle_composition() -> Result<()> {
        for relu in [false, true] {
            let vars = [
                Var::from_tensor(&(randn(&[700, 19], 3)? * 3.0)?.affine(1.0, 0.5)?)?,
                Var::from_tensor(&randn(&[19], 4)?)?,
                Var::from_tensor(&randn(&[19], 5)?)?,
            ];
            compare(
                &vars,
                |t| {
                    let (y, _, _) =
                        batch_norm_train(&t[0], &t[1], &t[2], 1e-5, relu)?.expect("cpu path");
                    Ok(y)
                },
                |t| {
                    let mean = t[0].mean_keepdim(0)?;
                    let c = t[0].broadcast_sub(&mean)?;
                    let var = c.sqr()?.mean_keepdim(0)?;
                    let y = c
                        .broadcast_div(&(var + 1e-5)?.sqrt()?)?
                        .broadcast_mul(&t[1])?
                        .broadcast_add(&t[2])?;
                    if relu { y.relu() } else { Ok(y) }
                },
                1e-4,
            )?;
        }
        // The returned statistics are the batch mean and biased variance.
        let x = randn(&[300, 3], 6)?;
        let ones = Tensor::ones(3, candle_core::DType::F32, &Device::Cpu)?;
        let (_, mean, var) =
            batch_norm_train(&x, &ones, &ones.zeros_like()?, 1e-5, false)?.expect("cpu path");
        let want_mean = x.mean(0)?.to_vec1::<f32>()?;
        let want_var = x.broadcast_sub(&x.mean_keepdim(0)?)?.sqr()?.mean(0)?;
        for c in 0..3 {
            assert!((mean[c] - want_mean[c]).abs() < 1e-5);
            assert!((var[c] - want_var.to_vec1::<f32>()?[c]).abs() < 1e-5);
        }
        Ok(())
    }

    #[test]
    fn layer_norm_matches_candle_composition() -> Result<()> {
        let vars = [
            Var::from_tensor(&randn(&[513, 24], 7)?.affine(2.0, 0.3)?)?,
            Var::from_tensor(&randn(&[24], 8)?)?,
            Var::from_tensor(&randn(&[24], 9)?)?,
        ];
        compare(
            &vars,
            |t| Ok(layer_norm_train(&t[0], &t[1], &t[2], 1e-5)?.expect("cpu path")),
            |t| candle_nn::ops::layer_norm_slow(&t[0], &t[1], &t[2], 1e-5),
            1e-4,
        )
    }

    #[test]
    fn linear_max_matches_candle_composition() -> Result<()> {
        // 3 clouds of 50 cells, 200 outputs: two column blocks, the second partial.
        let vars = [
            Var::from_tensor(&randn(&[150, 16], 10)?)?,
            Var::from_tensor(&randn(&[200, 16], 11)?)?,
        ];
        compare(
            &vars,
            |t| linear_max(&t[0], &t[1], 50),
            |t| t[0].matmul(&t[1].t()?)?.reshape((3, 50, 200))?.max(1),
            1e-5,
        )
    }

    #[test]
    fn reductions_do_not_depend_on_the_thread_count() -> Result<()> {
        let x = randn(&[5000, 33], 12)?;
        let w = randn(&[33], 13)?;
        let b = randn(&[33], 14)?;
        let run = |threads: usize| -> Result<Vec<f32>> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            pool.install(|| {
                let (y, _, _) = batch_norm_train(&x, &w, &b, 1e-5, true)?.expect("cpu path");
                values(&y)
            })
        };
        assert_eq!(run(1)?, run(3)?);
        Ok(())
    }
}
