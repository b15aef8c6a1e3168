//! Multi-head self-attention of one encoder layer (torch `nn.MultiheadAttention` layout) and the
//! choice of attention kernel.

use candle_core::Tensor;

use crate::attention::{AttentionDropout, attention, reference_attention};
use crate::fused::{Init, gemm_fused};
use crate::layers::{self, Mode};

/// Which attention kernel the encoder layers use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AttentionImpl {
    /// The fused, tiled CPU kernel [`crate::attention::attention`] (forward and backward; on
    /// non-CPU devices it falls back to the reference). In eval mode on an AVX-512 CPU the
    /// encoder layers and the NetVLAD head also run fused on plain slices (packed weights).
    #[default]
    Fused,
    /// Plain candle ops [`crate::attention::reference_attention`] (materialises the scores)
    /// and the candle composition of the encoder layers and the NetVLAD head: the yardstick of
    /// the fused path (the 1x1 convolutions use the packed kernels either way).
    Reference,
}

/// The attention-dropout seed of one call: a SplitMix64 mix of the model seed and the stream.
fn mix(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Self-attention without its output projection: `x: [batch * seq, d]` rows -> the heads'
/// outputs concatenated, `[batch * seq, d]` (the caller applies out_proj and the residual).
#[allow(clippy::too_many_arguments)]
pub(crate) fn self_attention(
    x: &Tensor,
    batch: usize,
    seq: usize,
    heads: usize,
    in_w: &Tensor,
    in_b: &Tensor,
    p: f32,
    seed: u64,
    stream: u64,
    mode: Mode,
    kernel: AttentionImpl,
) -> candle_core::Result<Tensor> {
    let d = x.dim(1)?;
    let hd = d / heads;
    // [B*N, 3d] with columns [q | k | v], each split into heads of hd.
    let qkv = match mode {
        Mode::Eval => gemm_fused(x, &in_w.t()?, Init::Bias(in_b), false)?,
        Mode::Train => layers::linear(x, in_w, Some(in_b))?,
    };
    let qkv = qkv
        .reshape((batch, seq, 3, heads, hd))?
        .permute((2, 0, 3, 1, 4))?
        .contiguous()?; // [3, B, H, N, hd]
    let q = qkv.get(0)?;
    let k = qkv.get(1)?;
    let v = qkv.get(2)?;
    let drop = match mode {
        Mode::Train if p > 0.0 => AttentionDropout {
            p,
            seed: mix(seed, stream),
        },
        _ => AttentionDropout::NONE,
    };
    let a = match kernel {
        AttentionImpl::Fused => attention(&q, &k, &v, &drop)?,
        AttentionImpl::Reference => reference_attention(&q, &k, &v, &drop)?,
    }; // [B, H, N, hd]
    a.transpose(1, 2)?.contiguous()?.reshape((batch * seq, d))
}
