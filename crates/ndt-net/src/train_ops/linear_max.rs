//! The T-Net's last 1x1 convolution fused with the max over each cloud's cells.

use candle_core::{CpuStorage, CustomOp2, Device, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

use super::{COL_BLOCK, Saved, contiguous, dims2, values};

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
        self.argmax.store(argmax);
        Ok((CpuStorage::F32(maxima), Shape::from((batch, out))))
    }

    fn bwd(
        &self,
        h: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let argmax = self.argmax.load("linear_max", "arg-max rows")?;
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
        argmax: Saved::empty(),
    };
    h.contiguous()?.apply_op2(&w.contiguous()?, op)
}
