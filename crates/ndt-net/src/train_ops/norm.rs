//! Train-mode BatchNorm (batch statistics, + ReLU) and LayerNorm as fused ops with a backward.

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::{
    ROW_CHUNK, Saved, affine_grads, check_vec, col_reduce, contiguous, dims2, map_rows, values,
};
use crate::fused::with_cpu_slice;

/// A train-mode BatchNorm's output `[rows, C]` with the batch mean and biased variance `[C]`.
pub(crate) type BatchNormOutput = (Tensor, Vec<f32>, Vec<f32>);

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
        let (dw, db) = affine_grads(rows, cols, &g, |r, c| {
            (xs[r * cols + c] - mean[c]) * inv_std[c]
        });
        let n = rows as f32;
        let mean_g: Vec<f32> = db.iter().map(|&s| s / n).collect();
        let mean_gx: Vec<f32> = dw.iter().map(|&s| s / n).collect();
        let k: Vec<f32> = (0..cols).map(|c| ws[c] * inv_std[c]).collect();
        let dx = map_rows(rows, cols, |r, o| {
            let (xr, gr) = (&xs[r * cols..(r + 1) * cols], &g[r * cols..(r + 1) * cols]);
            for c in 0..cols {
                let xhat = (xr[c] - mean[c]) * inv_std[c];
                o[c] = k[c] * (gr[c] - mean_g[c] - xhat * mean_gx[c]);
            }
        });
        norm_grads(dx, dw, db, rows, cols, x.device())
    }
}

/// The gradients of a normalisation op with inputs `(x [rows, cols], w [cols], b [cols])`.
fn norm_grads(
    dx: Vec<f32>,
    dw: Vec<f32>,
    db: Vec<f32>,
    rows: usize,
    cols: usize,
    dev: &Device,
) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    Ok((
        Some(Tensor::from_vec(dx, (rows, cols), dev)?),
        Some(Tensor::from_vec(dw, cols, dev)?),
        Some(Tensor::from_vec(db, cols, dev)?),
    ))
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
        self.stats.store(stats);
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
        let stats = self.stats.load("layer_norm", "row statistics")?;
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
        let (dw, db) = affine_grads(rows, cols, &g, |r, c| {
            let (mean, inv) = stats[r];
            (xs[r * cols + c] - mean) * inv
        });
        norm_grads(dx, dw, db, rows, cols, x.device())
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
        stats: Saved::empty(),
    };
    Ok(Some(x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        op,
    )?))
}
