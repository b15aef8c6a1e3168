//! Multi-head self-attention of one encoder layer (torch `nn.MultiheadAttention` layout) and the
//! choice of attention kernel.

use candle_core::Tensor;

use crate::layers::{self, Mode};

/// softmax(q k^T / sqrt(head_dim)) v for `q, k, v: [batch, heads, seq, head_dim]` contiguous,
/// with dropout `p` on the attention weights in train mode.
///
/// Plain candle (matmul + softmax), differentiable in train mode.
pub(crate) fn attention_plain(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    p: f32,
    seed: u64,
    stream: u64,
    mode: Mode,
) -> candle_core::Result<Tensor> {
    let hd = q.dim(3)?;
    let scale = 1.0 / (hd as f64).sqrt();
    let scores = (q.matmul(&k.t()?)? * scale)?;
    let w = layers::softmax_last(&scores, mode)?;
    let w = match mode {
        Mode::Train => layers::dropout(&w, p, seed, stream)?,
        Mode::Eval => w,
    };
    w.matmul(v)
}

/// Self-attention block: `x: [batch * seq, d]` rows -> `[batch * seq, d]` (before the residual).
#[allow(clippy::too_many_arguments)]
pub(crate) fn self_attention(
    x: &Tensor,
    batch: usize,
    seq: usize,
    heads: usize,
    in_w: &Tensor,
    in_b: &Tensor,
    out_w: &Tensor,
    out_b: &Tensor,
    p: f32,
    seed: u64,
    stream: u64,
    mode: Mode,
) -> candle_core::Result<Tensor> {
    let d = x.dim(1)?;
    let hd = d / heads;
    // [B*N, 3d] with columns [q | k | v], each split into heads of hd.
    let qkv = layers::linear(x, in_w, Some(in_b))?;
    let qkv = qkv
        .reshape((batch, seq, 3, heads, hd))?
        .permute((2, 0, 3, 1, 4))?
        .contiguous()?; // [3, B, H, N, hd]
    let q = qkv.get(0)?;
    let k = qkv.get(1)?;
    let v = qkv.get(2)?;
    let a = attention_plain(&q, &k, &v, p, seed, stream, mode)?; // [B, H, N, hd]
    let a = a.transpose(1, 2)?.contiguous()?.reshape((batch * seq, d))?;
    layers::linear(&a, out_w, Some(out_b))
}
