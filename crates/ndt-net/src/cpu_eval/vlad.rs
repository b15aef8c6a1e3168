//! NetVLADLoupe with context gating in eval mode on the CPU, on plain slices: soft assignment
//! (packed matmul + BN folded + softmax), residual aggregation `x^T a - a_sum w2` with the
//! attention's register-tiled kernel, intra and global L2 normalisation, the hidden projection
//! as one bandwidth-bound pass over its `[emb * clusters, output_dim]` weight for the whole
//! batch, BN and the gating.
//!
//! Shapes: features `[batch * n, emb]`, clusters `K` (any: the soft assignment is padded to a
//! multiple of 16 with columns of probability 0), descriptor
//! `[batch, output_dim]`. Reductions use a fixed chunking, so results do not depend on the
//! number of threads.

use rayon::prelude::*;

use super::gemm::{Epilogue, Isa, OutMap, Threads, matmul};
use super::packed::VladPacked;
use crate::attention::{eval_gemm, exp2};

/// Feature dims per task of the aggregation (a multiple of 16).
const AGG_COLS: usize = 128;

/// Rows of the hidden weight per task of the projection (fixed, for determinism).
const HIDDEN_ROWS: usize = 2048;

/// `x / max(||x||, 1e-12)` in place (torch `F.normalize`).
fn l2_normalize(x: &mut [f32]) {
    let norm = x.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    for v in x {
        *v /= norm;
    }
}

/// Descriptors `[batch, out]` of `feats: [batch * n, emb]`; `hidden`: `hidden1_weights`,
/// `[emb * K, out]` row-major (row index `d * K + k`).
pub(crate) fn netvlad(
    feats: &[f32],
    batch: usize,
    n: usize,
    w: &VladPacked,
    hidden: &[f32],
) -> Vec<f32> {
    let (emb, k16, k) = (w.cluster.k(), w.cluster.n(), w.clusters);
    let level = w.cluster.isa();
    let out_dim = w.bn2.0.len();
    assert_eq!(feats.len(), batch * n * emb, "netvlad: features size");
    assert_eq!(hidden.len(), emb * k * out_dim, "netvlad: hidden size");
    assert!(
        k <= k16 && k16 == w.cluster_shift.len(),
        "netvlad: cluster padding"
    );
    // Soft assignment: softmax over clusters of x . (W s) + t (padding columns: -inf).
    let mut act = vec![0.0f32; batch * n * k16];
    let epi = Epilogue {
        bias: Some(&w.cluster_shift),
        ..Epilogue::default()
    };
    let map = OutMap::rows(batch * n, k16);
    matmul(
        (feats, batch * n, emb),
        &w.cluster,
        epi,
        &mut act,
        &map,
        Threads::Parallel,
    );
    act.par_chunks_mut(k16 * 64)
        .for_each(|rows| softmax_rows(level, rows, k16));
    if k < k16 {
        // Drop the padding columns (their probabilities are below 2^-126).
        let mut compact = vec![0.0f32; batch * n * k];
        for (dst, src) in compact.chunks_exact_mut(k).zip(act.chunks_exact(k16)) {
            dst.copy_from_slice(&src[..k]);
        }
        act = compact;
    }
    // vlad[b, d, k] = sum_n x[n, d] act[n, k] - a_sum[k] w2[d, k], normalised over d for each
    // k, then over all d * K values.
    let mut vlad = vec![0.0f32; batch * emb * k];
    for ((x, a), v) in feats
        .chunks_exact(n * emb)
        .zip(act.chunks_exact(n * k))
        .zip(vlad.chunks_exact_mut(emb * k))
    {
        let mut a_sum = vec![0.0f32; k];
        for row in a.chunks_exact(k) {
            for (s, &y) in a_sum.iter_mut().zip(row) {
                *s += y;
            }
        }
        // Per block of AGG_COLS feature dims: vlad^T[k, d] = sum_i a[i, k] x[i, d] (a^T as
        // strides, x row-major: no 4 KiB-strided walks), then transposed into vlad[d, k].
        v.par_chunks_mut(AGG_COLS * k)
            .enumerate()
            .for_each(|(blk, out)| {
                let d0 = blk * AGG_COLS;
                let cols = out.len() / k;
                let mut vt = vec![0.0f32; k * cols];
                eval_gemm(
                    level,
                    (a, 1, k),
                    (&x[d0..], emb),
                    (&mut vt, cols),
                    (k, cols, n),
                );
                for (r, row) in out.chunks_exact_mut(k).enumerate() {
                    let w2 = &w.w2[(d0 + r) * k..(d0 + r + 1) * k];
                    for (c, (o, (&s, &wc))) in row.iter_mut().zip(a_sum.iter().zip(w2)).enumerate()
                    {
                        *o = vt[c * cols + r] - s * wc;
                    }
                }
            });
        // Intra-normalisation: each cluster's column over d.
        for c in 0..k {
            let norm = (0..emb)
                .map(|d| v[d * k + c] * v[d * k + c])
                .sum::<f32>()
                .sqrt()
                .max(1e-12);
            for d in 0..emb {
                v[d * k + c] /= norm;
            }
        }
        l2_normalize(v);
    }
    // Hidden projection: one pass over the weight for all clouds; partial sums per chunk of
    // rows, added in chunk order.
    let rows_total = emb * k;
    let partials: Vec<Vec<f32>> = hidden
        .par_chunks(HIDDEN_ROWS * out_dim)
        .enumerate()
        .map(|(c, h)| {
            let i0 = c * HIDDEN_ROWS;
            let mut acc = vec![0.0f32; batch * out_dim];
            hidden_chunk(level, h, out_dim, &vlad, rows_total, i0, &mut acc);
            acc
        })
        .collect();
    let mut y = vec![0.0f32; batch * out_dim];
    for p in &partials {
        for (o, &v) in y.iter_mut().zip(p) {
            *o += v;
        }
    }
    // BN, then context gating: y * sigmoid(BN(y . G)).
    for y_b in y.chunks_exact_mut(out_dim) {
        for ((v, &s), &t) in y_b.iter_mut().zip(&w.bn2.0).zip(&w.bn2.1) {
            *v = *v * s + t;
        }
        let mut g = vec![0.0f32; out_dim];
        for (&yi, g_row) in y_b.iter().zip(w.gating.chunks_exact(out_dim)) {
            for (o, &gv) in g.iter_mut().zip(g_row) {
                *o += yi * gv;
            }
        }
        for (((v, &gv), &s), &t) in y_b
            .iter_mut()
            .zip(&g)
            .zip(&w.gating_bn.0)
            .zip(&w.gating_bn.1)
        {
            let z = gv * s + t;
            *v *= 1.0 / (1.0 + (-z).exp());
        }
    }
    y
}

/// `acc[b, :] += sum_r vlad[b, i0 + r] * h[r, :]` over the rows `r` of the chunk `h`
/// (`[rows, out_dim]`), for every cloud `b` (`vlad` holds `rows_total` values per cloud), with
/// the code compiled for `level` (which must run on this CPU).
fn hidden_chunk(
    level: Isa,
    h: &[f32],
    out_dim: usize,
    vlad: &[f32],
    rows_total: usize,
    i0: usize,
    acc: &mut [f32],
) {
    assert!(level.supported(), "hidden_chunk: {level} does not run here");
    let args = (h, out_dim, vlad, rows_total, i0, acc);
    // SAFETY: `level` runs on this CPU (asserted above).
    match level {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { hidden_chunk_avx512(args) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { hidden_chunk_avx2(args) },
        _ => hidden_chunk_body::<{ ndt_cpu::PORTABLE_FMA }>(args),
    }
}

/// The arguments of [`hidden_chunk`], passed through its per-level entries.
type HiddenArgs<'a> = (&'a [f32], usize, &'a [f32], usize, usize, &'a mut [f32]);

/// # Safety
/// The CPU must support AVX-512F and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,fma")]
unsafe fn hidden_chunk_avx512(a: HiddenArgs<'_>) {
    hidden_chunk_body::<true>(a)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hidden_chunk_avx2(a: HiddenArgs<'_>) {
    hidden_chunk_body::<true>(a)
}

#[inline(always)]
fn hidden_chunk_body<const FMA: bool>((h, out_dim, vlad, rows_total, i0, acc): HiddenArgs<'_>) {
    for (r, h_row) in h.chunks_exact(out_dim).enumerate() {
        for (b, acc_b) in acc.chunks_exact_mut(out_dim).enumerate() {
            let xv = vlad[b * rows_total + i0 + r];
            for (o, &hv) in acc_b.iter_mut().zip(h_row) {
                *o = if FMA {
                    xv.mul_add(hv, *o)
                } else {
                    *o + xv * hv
                };
            }
        }
    }
}

/// In-place softmax of each `k`-wide row, compiled for `level` (which must run here).
fn softmax_rows(level: Isa, rows: &mut [f32], k: usize) {
    assert!(level.supported(), "softmax_rows: {level} does not run here");
    // SAFETY: `level` runs on this CPU (asserted above).
    match level {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { softmax_rows_avx512(rows, k) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { softmax_rows_avx2(rows, k) },
        _ => softmax_rows_body::<{ ndt_cpu::PORTABLE_FMA }>(rows, k),
    }
}

/// # Safety
/// The CPU must support AVX-512F and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,fma")]
unsafe fn softmax_rows_avx512(rows: &mut [f32], k: usize) {
    softmax_rows_body::<true>(rows, k)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softmax_rows_avx2(rows: &mut [f32], k: usize) {
    softmax_rows_body::<true>(rows, k)
}

#[inline(always)]
fn softmax_rows_body<const FMA: bool>(rows: &mut [f32], k: usize) {
    for row in rows.chunks_exact_mut(k) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        let mut s = 0.0f32;
        for v in row.iter_mut() {
            *v = exp2((*v - m) * std::f32::consts::LOG2_E, FMA);
            s += *v;
        }
        let inv = 1.0 / s;
        for v in row.iter_mut() {
            *v *= inv;
        }
    }
}
