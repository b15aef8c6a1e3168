//! Fused backward pass (flash-attention-2 style). Per `(batch, head, chunk of key columns)` a
//! rayon task walks its key tiles (outer) and all query-row blocks (inner), recomputing each
//! `[BR, BC]` probability tile from the saved row log-sum-exp and regenerating the dropout mask
//! from the hash, so nothing of size `[seq, seq]` is stored:
//! `P = 2^(S2 - lse2)`, `D_i = rowsum(dO_i * O_i)`, `dV_j += (P*M)^T dO_i`,
//! `dS = P * ((dO_i V_j^T) * M - D_i)`, `dQ_i += dS K_j / sqrt(d)`, `dK_j += dS^T Q_i / sqrt(d)`
//! (`M` = keep-mask times `1/(1-p)`). Each task owns its dK/dV columns; its partial dQ is
//! summed with the other chunks of the head in chunk order, so results are deterministic.

use rayon::prelude::*;

use super::forward::{BC, BR, COL_PAD, Dims, ROW_PAD, transpose_into};
use super::kernels::{GemmShape, Isa, Kernels, PORTABLE_FMA, Portable, exp2, round_up};
use super::mask::{DropoutPlan, cell_hash, row_key};

/// Inputs of the backward pass, all contiguous, in the layouts of [`Dims`].
#[derive(Clone, Copy)]
pub(crate) struct BwdInputs<'a> {
    /// `[batch, heads, nq, d]`.
    pub q: &'a [f32],
    /// `[batch, heads, nk, d]`.
    pub k: &'a [f32],
    /// `[batch, heads, nk, d]`.
    pub v: &'a [f32],
    /// Forward output `[batch, heads, nq, d]`.
    pub o: &'a [f32],
    /// Gradient of the output `[batch, heads, nq, d]`.
    pub d_o: &'a [f32],
    /// Base-2 log-sum-exp of the score rows `[batch, heads, nq]`.
    pub lse2: &'a [f32],
}

/// Gradients, in the layouts of the inputs.
pub(crate) struct Grads {
    pub dq: Vec<f32>,
    pub dk: Vec<f32>,
    pub dv: Vec<f32>,
}

/// One head's slices.
#[derive(Clone, Copy)]
struct Head<'a> {
    q: &'a [f32],
    k: &'a [f32],
    v: &'a [f32],
    o: &'a [f32],
    d_o: &'a [f32],
    lse2: &'a [f32],
    batch: usize,
    head: usize,
}

/// One task: a chunk of key columns `[col0, col0 + ncols)` of one head.
struct Task<'a> {
    dims: Dims,
    head: Head<'a>,
    col0: usize,
    plan: DropoutPlan,
}

/// Key-column chunks per head: depends on the shape only (not on the thread count), so the
/// dQ summation order, and hence the result, is the same on every machine.
fn chunks_per_head(dims: Dims) -> usize {
    let blocks = dims.nk.div_ceil(BC).max(1);
    let bh = (dims.batch * dims.heads).max(1);
    16usize.div_ceil(bh).clamp(1, blocks)
}

/// The fused backward.
pub(crate) fn backward(isa: Isa, dims: Dims, inp: BwdInputs<'_>, plan: DropoutPlan) -> Grads {
    let Dims {
        batch,
        heads,
        nq,
        nk,
        d,
    } = dims;
    let bh = batch * heads;
    let mut dq = vec![0.0f32; bh * nq * d];
    let mut dk = vec![0.0f32; bh * nk * d];
    let mut dv = vec![0.0f32; bh * nk * d];
    if dq.is_empty() || dk.is_empty() {
        return Grads { dq, dk, dv };
    }
    let blocks_per_chunk = nk.div_ceil(BC).div_ceil(chunks_per_head(dims));
    let cols_per_chunk = blocks_per_chunk * BC;
    let scale = dims.scale();
    dq.par_chunks_mut(nq * d)
        .zip(dk.par_chunks_mut(nk * d))
        .zip(dv.par_chunks_mut(nk * d))
        .enumerate()
        .for_each(|(i, ((dq_h, dk_h), dv_h))| {
            let qh = i * nq * d..(i + 1) * nq * d;
            let kh = i * nk * d..(i + 1) * nk * d;
            let head = Head {
                q: &inp.q[qh.clone()],
                k: &inp.k[kh.clone()],
                v: &inp.v[kh],
                o: &inp.o[qh.clone()],
                d_o: &inp.d_o[qh],
                lse2: &inp.lse2[i * nq..(i + 1) * nq],
                batch: i / heads,
                head: i % heads,
            };
            let partials: Vec<Vec<f32>> = dk_h
                .par_chunks_mut(cols_per_chunk * d)
                .zip(dv_h.par_chunks_mut(cols_per_chunk * d))
                .enumerate()
                .map(|(c, (dk_c, dv_c))| {
                    let task = Task {
                        dims,
                        head,
                        col0: c * cols_per_chunk,
                        plan,
                    };
                    run_task(isa, &task, dk_c, dv_c)
                })
                .collect();
            for part in &partials {
                for (g, &p) in dq_h.iter_mut().zip(part) {
                    *g += p;
                }
            }
            for g in dq_h.iter_mut() {
                *g *= scale;
            }
        });
    Grads { dq, dk, dv }
}

/// Dispatches one task to the kernels of `isa`; returns its partial (unscaled) dQ `[nq8, d]`.
fn run_task(isa: Isa, task: &Task<'_>, dk: &mut [f32], dv: &mut [f32]) -> Vec<f32> {
    match isa {
        // SAFETY: `Isa::Avx512` / `Isa::Avx2Fma` are only chosen after run-time detection.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { task_avx512(task, dk, dv) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => unsafe { task_avx2(task, dk, dv) },
        // SAFETY: the baseline kernels need no CPU feature.
        Isa::Portable => unsafe { task_body::<Portable<PORTABLE_FMA>>(task, dk, dv) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
unsafe fn task_avx512(task: &Task<'_>, dk: &mut [f32], dv: &mut [f32]) -> Vec<f32> {
    // SAFETY: AVX-512F is enabled for this function.
    unsafe { task_body::<super::kernels::Avx512>(task, dk, dv) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn task_avx2(task: &Task<'_>, dk: &mut [f32], dv: &mut [f32]) -> Vec<f32> {
    // SAFETY: AVX2 and FMA are enabled for this function.
    unsafe { task_body::<super::kernels::Avx2>(task, dk, dv) }
}

/// Gradients of one chunk of key columns; `dk`, `dv`: `[ncols, d]` (written), returns the
/// partial dQ (without the `1/sqrt(d)` factor) as `[nq8, d]`.
///
/// # Safety
/// The CPU must support the ISA of `K`.
#[inline(always)]
unsafe fn task_body<K: Kernels>(t: &Task<'_>, dk: &mut [f32], dv: &mut [f32]) -> Vec<f32> {
    let Dims { nq, d, .. } = t.dims;
    let h = t.head;
    let plan = t.plan;
    let ncols = dk.len() / d;
    let ncols_pad = round_up(ncols, COL_PAD);
    let nq8 = round_up(nq, ROW_PAD);
    let scale2 = t.dims.scale2();
    let scale = t.dims.scale();

    let mut qs = vec![0.0f32; nq8 * d];
    for (dst, &src) in qs.iter_mut().zip(h.q) {
        *dst = src * scale2;
    }
    let mut dop = vec![0.0f32; nq8 * d];
    dop[..nq * d].copy_from_slice(h.d_o);
    let drow: Vec<f32> = h
        .d_o
        .chunks_exact(d)
        .zip(h.o.chunks_exact(d))
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x * y).sum())
        .collect();
    let mut kt = vec![0.0f32; d * ncols_pad];
    transpose_into(h.k, d, t.col0, ncols, &mut kt);
    let mut vt = vec![0.0f32; d * ncols_pad];
    transpose_into(h.v, d, t.col0, ncols, &mut vt);
    let keys: Vec<u32> = if plan.active {
        (0..nq)
            .map(|r| row_key(plan.seed, h.batch, h.head, r))
            .collect()
    } else {
        Vec::new()
    };

    let stride = BC.min(ncols_pad);
    let mut dq = vec![0.0f32; nq8 * d];
    let mut s = vec![0.0f32; BR * stride];
    let mut dp = vec![0.0f32; BR * stride];
    let mut dk_acc = vec![0.0f32; stride * d];
    let mut dv_acc = vec![0.0f32; stride * d];

    let mut jb = 0;
    while jb < ncols {
        let bc = BC.min(ncols - jb);
        let bc_pad = round_up(bc, COL_PAD);
        let col = t.col0 + jb;
        dk_acc.fill(0.0);
        dv_acc.fill(0.0);
        let mut i0 = 0;
        while i0 < nq {
            let br = BR.min(nq - i0);
            let br_pad = round_up(br, ROW_PAD);
            let tile = GemmShape {
                m: br_pad,
                n: bc_pad,
                k: d,
                lhs_rs: d,
                lhs_cs: 1,
                rhs_rs: ncols_pad,
                out_rs: stride,
                accumulate: false,
            };
            // SAFETY (all gemm calls): the caller guarantees the ISA; bounds are checked inside.
            unsafe {
                K::gemm(tile, &qs[i0 * d..], &kt[jb..], &mut s);
                K::gemm(tile, &dop[i0 * d..], &vt[jb..], &mut dp);
            }
            for r in 0..br_pad {
                let s_row = &mut s[r * stride..r * stride + bc_pad];
                let dp_row = &mut dp[r * stride..r * stride + bc_pad];
                if r >= br {
                    s_row.fill(0.0);
                    dp_row.fill(0.0);
                    continue;
                }
                let (s_val, s_pad) = s_row.split_at_mut(bc);
                let (dp_val, dp_pad) = dp_row.split_at_mut(bc);
                s_pad.fill(0.0);
                dp_pad.fill(0.0);
                let lse = h.lse2[i0 + r];
                let dd = drow[i0 + r];
                if plan.active {
                    let key = keys[i0 + r];
                    let ks = plan.keep_scale;
                    for (c, (sv, dv_)) in s_val.iter_mut().zip(dp_val.iter_mut()).enumerate() {
                        let p = exp2(*sv - lse, K::FMA);
                        let keep = cell_hash(key, (col + c) as u32) >= plan.threshold;
                        let dpv = if keep { *dv_ * ks } else { 0.0 };
                        *dv_ = p * (dpv - dd);
                        *sv = if keep { p * ks } else { 0.0 };
                    }
                } else {
                    for (sv, dv_) in s_val.iter_mut().zip(dp_val.iter_mut()) {
                        let p = exp2(*sv - lse, K::FMA);
                        *dv_ = p * (*dv_ - dd);
                        *sv = p;
                    }
                }
            }
            let transposed = GemmShape {
                m: bc_pad,
                n: d,
                k: br,
                lhs_rs: 1,
                lhs_cs: stride,
                rhs_rs: d,
                out_rs: d,
                accumulate: true,
            };
            let dq_tile = GemmShape {
                m: br_pad,
                n: d,
                k: bc,
                lhs_rs: stride,
                lhs_cs: 1,
                rhs_rs: d,
                out_rs: d,
                accumulate: true,
            };
            unsafe {
                K::gemm(transposed, &s, &dop[i0 * d..], &mut dv_acc);
                K::gemm(transposed, &dp, &h.q[i0 * d..], &mut dk_acc);
                K::gemm(dq_tile, &dp, &h.k[col * d..], &mut dq[i0 * d..]);
            }
            i0 += br;
        }
        for (g, &a) in dk[jb * d..(jb + bc) * d].iter_mut().zip(&dk_acc) {
            *g = a * scale;
        }
        dv[jb * d..(jb + bc) * d].copy_from_slice(&dv_acc[..bc * d]);
        jb += bc;
    }
    dq
}
