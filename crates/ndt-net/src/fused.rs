//! Eval-only fused linear layers on the CPU: one `gemm`-crate call whose destination is preloaded
//! with the bias (and optionally a residual), followed by an in-place ReLU ([`gemm_fused`], the
//! candle composition's layers); and the tensor glue of the packed kernels ([`packed_linear`]).
//! Other devices, and train mode, use the plain candle ops.

use candle_core::{Device, Storage, Tensor};
use rayon::prelude::*;

use crate::cpu_eval::gemm::{Isa, PackedRhs};

/// What the destination holds before the product is accumulated into it.
pub(crate) enum Init<'a> {
    /// A bias `[n]` broadcast over rows: `y = x . W + b`.
    Bias(&'a Tensor),
    /// A bias `[n]` plus a residual `[m, n]`: `y = r + x . W + b`.
    BiasResidual(&'a Tensor, &'a Tensor),
}

/// `act(init + x . rhs)` for `x: [m, k]` and `rhs` a logical `[k, n]` matrix (any strides with a
/// unit stride, e.g. `w.t()` of a `[n, k]` weight), `act` = ReLU when `relu`.
pub(crate) fn gemm_fused(
    x: &Tensor,
    rhs: &Tensor,
    init: Init<'_>,
    relu: bool,
) -> candle_core::Result<Tensor> {
    if !matches!(x.device(), Device::Cpu) {
        let mut y = x.matmul(rhs)?;
        match init {
            Init::Bias(b) => y = y.broadcast_add(b)?,
            Init::BiasResidual(b, r) => y = (y.broadcast_add(b)? + r)?,
        }
        return if relu { y.relu() } else { Ok(y) };
    }
    let x = x.contiguous()?;
    let (m, k) = x.dims2()?;
    let (k2, n) = rhs.dims2()?;
    if k != k2 {
        candle_core::bail!("gemm_fused: x {:?} vs rhs {:?}", x.dims(), rhs.dims());
    }
    let rhs = {
        let s = rhs.stride();
        if s[0] == 1 || s[1] == 1 {
            rhs.clone()
        } else {
            rhs.contiguous()?
        }
    };
    let mut dst = vec![0f32; m * n];
    let read_dst = match init {
        Init::Bias(b) => {
            let b = b.to_vec1::<f32>()?;
            dst.par_chunks_mut(n)
                .for_each(|row| row.copy_from_slice(&b));
            true
        }
        Init::BiasResidual(b, r) => {
            let b = b.to_vec1::<f32>()?;
            let r = r.contiguous()?;
            if r.dims() != [m, n] {
                candle_core::bail!("gemm_fused: residual {:?} vs [{m}, {n}]", r.dims());
            }
            with_cpu_slice(&r, |rs| {
                dst.par_chunks_mut(n)
                    .zip(rs.par_chunks(n))
                    .for_each(|(row, res)| {
                        for ((d, &rv), &bv) in row.iter_mut().zip(res).zip(&b) {
                            *d = rv + bv;
                        }
                    })
            })?;
            true
        }
    };
    let (rhs_rs, rhs_cs) = (rhs.stride()[0] as isize, rhs.stride()[1] as isize);
    let threads = candle_core::utils::get_num_threads();
    let par = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    with_cpu_slice(&x, |xs| {
        with_cpu_slice(&rhs, |ws| {
            // SAFETY: `xs` holds m*k contiguous values, `ws` the [k, n] matrix at strides
            // (rhs_rs, rhs_cs) from its start offset (checked by the layout), `dst` m*n values;
            // the three buffers do not overlap.
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    dst.as_mut_ptr(),
                    1,
                    n as isize,
                    read_dst,
                    xs.as_ptr(),
                    1,
                    k as isize,
                    ws.as_ptr(),
                    rhs_cs,
                    rhs_rs,
                    1.0f32,
                    1.0f32,
                    false,
                    false,
                    false,
                    par,
                )
            }
        })
    })??;
    if relu {
        dst.par_chunks_mut(1 << 14).for_each(|c| {
            for v in c {
                if *v < 0.0 {
                    *v = 0.0;
                }
            }
        });
    }
    Tensor::from_vec(dst, (m, n), &Device::Cpu)
}

/// `act(x . (W^T s) + t)` in eval: a bias-free layer `w: [n, k]` followed by a BatchNorm
/// folded as per-output `scale`/`shift` (`[n]`), `act` = ReLU when `relu`: the folded weight
/// goes through [`gemm_fused`] (the packed path is [`packed_linear`] of a `PackedBn`).
pub(crate) fn linear_scaled(
    x: &Tensor,
    w: &Tensor,
    scale: &Tensor,
    shift: &Tensor,
    relu: bool,
) -> candle_core::Result<Tensor> {
    let w = w.broadcast_mul(&scale.unsqueeze(1)?)?;
    gemm_fused(x, &w.t()?, Init::Bias(shift), relu)
}

/// Packs a CPU weight `w: [n, k]` (torch layout, `B = w^T`) straight from its storage for
/// the kernels of `level`, output columns optionally scaled (a folded BatchNorm).
pub(crate) fn pack_out_in(
    level: Isa,
    w: &Tensor,
    col_scale: Option<&[f32]>,
) -> candle_core::Result<PackedRhs> {
    let (n, k) = w.dims2()?;
    let w = w.contiguous()?;
    with_cpu_slice(&w, |s| {
        PackedRhs::from_out_in_for(level, &s[..n * k], n, k, col_scale)
    })
}

/// Packs a CPU matrix `b: [k, n]` (`B = b`) straight from its storage for the kernels of
/// `level`, columns optionally scaled.
pub(crate) fn pack_in_out(
    level: Isa,
    b: &Tensor,
    col_scale: Option<&[f32]>,
) -> candle_core::Result<PackedRhs> {
    let (k, n) = b.dims2()?;
    let b = b.contiguous()?;
    with_cpu_slice(&b, |s| {
        PackedRhs::from_in_out_for(level, &s[..k * n], k, n, col_scale)
    })
}

/// `act(x . B + bias)` for `x: [m, k]` (any CPU tensor) through the packed kernels: a folded
/// BatchNorm layer (`PackedBn`: its shift is the bias) or a biased 1x1 convolution.
pub(crate) fn packed_linear(
    x: &Tensor,
    packed: &PackedRhs,
    bias: &[f32],
    relu: bool,
) -> candle_core::Result<Tensor> {
    use crate::cpu_eval::gemm::{Epilogue, OutMap, Threads, matmul};
    let x = x.contiguous()?;
    let (m, k) = x.dims2()?;
    let n = packed.n();
    if packed.k() != k || bias.len() != n {
        candle_core::bail!(
            "packed gemm: x {:?}, B [{}, {n}], bias of {} values",
            x.dims(),
            packed.k(),
            bias.len()
        );
    }
    let mut dst = vec![0.0f32; m * n];
    with_cpu_slice(&x, |xs| {
        let epi = Epilogue {
            bias: Some(bias),
            residual: None,
            relu,
        };
        let map = OutMap::rows(m, n);
        matmul(
            (&xs[..m * k], m, k),
            packed,
            epi,
            &mut dst,
            &map,
            Threads::Parallel,
        )
    })?;
    Tensor::from_vec(dst, (m, n), &Device::Cpu)
}

/// Runs `f` on the f32 CPU data of `t` from its start offset, after checking that the data
/// covers its layout.
pub(crate) fn with_cpu_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => {
            let all = cpu.as_slice::<f32>()?;
            let start = layout.start_offset();
            // Largest linear index reachable through the layout.
            let span: usize = layout
                .dims()
                .iter()
                .zip(layout.stride())
                .map(|(&d, &s)| d.saturating_sub(1) * s)
                .sum::<usize>()
                + 1;
            if start + span > all.len() {
                candle_core::bail!("with_cpu_slice: layout exceeds storage");
            }
            Ok(f(&all[start..]))
        }
        _ => candle_core::bail!("with_cpu_slice: not a CPU tensor"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_gemm_matches_candle_composition() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (37, 19), &dev)?;
        let w = Tensor::randn(0f32, 1.0, (23, 19), &dev)?; // [n, k]
        let w_kn = Tensor::randn(0f32, 1.0, (19, 23), &dev)?; // [k, n]
        let b = Tensor::randn(0f32, 1.0, 23, &dev)?;
        let r = Tensor::randn(0f32, 1.0, (37, 23), &dev)?;
        let max_diff = |a: &Tensor, e: &Tensor| -> candle_core::Result<f32> {
            (a - e)?.abs()?.max_all()?.to_scalar::<f32>()
        };
        let wt = w.t()?;
        let plain = x.matmul(&wt)?;
        let e = plain.broadcast_add(&b)?.relu()?;
        assert!(max_diff(&gemm_fused(&x, &wt, Init::Bias(&b), true)?, &e)? < 1e-5);
        let e = (x.matmul(&w_kn)?.broadcast_add(&b)? + &r)?;
        let got = gemm_fused(&x, &w_kn, Init::BiasResidual(&b, &r), false)?;
        assert!(max_diff(&got, &e)? < 1e-5);
        Ok(())
    }
}
