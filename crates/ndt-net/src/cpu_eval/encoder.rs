//! One post-norm transformer encoder layer in eval mode on the CPU, fused per block of rows:
//! the q/k/v projection writes the heads' layout directly, the fused attention runs on plain
//! slices, then each block of [`MB`] rows goes through out-proj + residual + LayerNorm,
//! feed-forward (ReLU) + residual + LayerNorm while it is in L2, so no `[rows, feed_forward]`
//! matrix is ever materialised.
//!
//! Shapes: `h: [batch * seq, d]` row-major, heads of `hd = d / heads` (a multiple of 16).

use rayon::prelude::*;

use super::gemm::{Epilogue, OutMap, PackedRhs, Threads, matmul};

/// Rows per task of the fused out-proj / feed-forward pipeline: each task streams the layer's
/// weights (3 MiB at paper size) once, so blocks are large; the `[ROWS, feed_forward]`
/// intermediate (1 MiB at paper size) stays in L2.
const ROWS: usize = 256;
use crate::attention::attention_eval_slices;

/// The packed weights of one encoder layer (torch `TransformerEncoderLayer` names).
pub(crate) struct EncoderWeights {
    pub heads: usize,
    /// `in_proj_weight^T`, `[d, 3d]`, columns `[q | k | v]`.
    pub qkv: PackedRhs,
    pub qkv_b: Vec<f32>,
    /// `out_proj.weight^T`, `[d, d]`.
    pub out: PackedRhs,
    pub out_b: Vec<f32>,
    /// `linear1.weight^T`, `[d, feed_forward]`.
    pub ff1: PackedRhs,
    pub ff1_b: Vec<f32>,
    /// `linear2.weight^T`, `[feed_forward, d]`.
    pub ff2: PackedRhs,
    pub ff2_b: Vec<f32>,
    /// `norm1` and `norm2` (weight, bias), `[d]` each.
    pub norm1: (Vec<f32>, Vec<f32>),
    pub norm2: (Vec<f32>, Vec<f32>),
    pub eps: f32,
}

impl EncoderWeights {
    /// Whether the fused path handles these sizes (the packed kernels need widths that are
    /// multiples of 16, the heads too); every CPU runs it.
    pub fn supports(d: usize, heads: usize, feed_forward: usize) -> bool {
        heads > 0
            && d.is_multiple_of(heads)
            && (d / heads).is_multiple_of(16)
            && feed_forward.is_multiple_of(16)
    }
}

/// In-place LayerNorm of each `d`-wide row of `x` (biased variance, two passes in f32 as
/// torch does).
pub(crate) fn layer_norm_rows(x: &mut [f32], d: usize, weight: &[f32], bias: &[f32], eps: f32) {
    for row in x.chunks_exact_mut(d) {
        let mean = row.iter().sum::<f32>() / d as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        let inv = 1.0 / (var + eps).sqrt();
        for ((v, &w), &b) in row.iter_mut().zip(weight).zip(bias) {
            *v = (*v - mean) * inv * w + b;
        }
    }
}

/// The layer's output `[batch * seq, d]` for `h: [batch * seq, d]`; `qkv` is scratch space
/// (resized to `3 * seq * d`), reused across layers.
pub(crate) fn encoder_layer(
    h: &[f32],
    batch: usize,
    seq: usize,
    w: &EncoderWeights,
    qkv: &mut Vec<f32>,
) -> Vec<f32> {
    let d = w.out.n();
    let ff = w.ff1.n();
    let heads = w.heads;
    let hd = d / heads;
    assert_eq!(h.len(), batch * seq * d, "encoder_layer: input size");
    assert!(
        w.qkv.k() == d && w.qkv.n() == 3 * d && w.out.k() == d && w.ff1.k() == d,
        "encoder_layer: weight shapes"
    );
    assert!(
        w.ff2.k() == ff && w.ff2.n() == d,
        "encoder_layer: weight shapes"
    );
    let mut out = vec![0.0f32; batch * seq * d];
    let map = OutMap::heads(seq, 3, heads, hd);
    qkv.resize(3 * seq * d, 0.0);
    for (h_b, out_b) in h.chunks_exact(seq * d).zip(out.chunks_exact_mut(seq * d)) {
        let epi = Epilogue {
            bias: Some(&w.qkv_b),
            ..Epilogue::default()
        };
        matmul((h_b, seq, d), &w.qkv, epi, qkv, &map, Threads::Parallel); // [3, heads, seq, hd]
        let (q, kv) = qkv.split_at(seq * d);
        let (k, v) = kv.split_at(seq * d);
        let level = w.qkv.isa();
        let att = attention_eval_slices(level, 1, heads, seq, hd, q, k, v); // [heads, seq, hd]
        out_b
            .par_chunks_mut(ROWS * d)
            .zip(h_b.par_chunks(ROWS * d))
            .enumerate()
            .for_each(|(blk, (y, h_rows))| {
                let (r0, rows) = (blk * ROWS, y.len() / d);
                // The heads of these rows side by side: [rows, d].
                let mut a = vec![0.0f32; rows * d];
                for (r, a_row) in a.chunks_exact_mut(d).enumerate() {
                    for (hh, dst) in a_row.chunks_exact_mut(hd).enumerate() {
                        let src = (hh * seq + r0 + r) * hd;
                        dst.copy_from_slice(&att[src..src + hd]);
                    }
                }
                let plain = OutMap::rows(rows, d);
                let mut h1 = vec![0.0f32; rows * d];
                let epi = Epilogue {
                    bias: Some(&w.out_b),
                    residual: Some(h_rows),
                    relu: false,
                };
                matmul((&a, rows, d), &w.out, epi, &mut h1, &plain, Threads::Serial);
                layer_norm_rows(&mut h1, d, &w.norm1.0, &w.norm1.1, w.eps);
                let mut f = vec![0.0f32; rows * ff];
                let epi = Epilogue {
                    bias: Some(&w.ff1_b),
                    residual: None,
                    relu: true,
                };
                let ff_map = OutMap::rows(rows, ff);
                matmul(
                    (&h1, rows, d),
                    &w.ff1,
                    epi,
                    &mut f,
                    &ff_map,
                    Threads::Serial,
                );
                let epi = Epilogue {
                    bias: Some(&w.ff2_b),
                    residual: Some(&h1),
                    relu: false,
                };
                matmul((&f, rows, ff), &w.ff2, epi, y, &plain, Threads::Serial);
                layer_norm_rows(y, d, &w.norm2.0, &w.norm2.1, w.eps);
            });
    }
    out
}
