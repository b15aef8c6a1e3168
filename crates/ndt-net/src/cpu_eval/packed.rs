//! The packed eval weights of a whole network for one instruction-set level: what the fused
//! CPU eval forward reads instead of the candle parameters. Built per forward by
//! [`crate::NdtTransformer`] (its weights may change between forwards), or once by
//! [`crate::FrozenNet`], which owns its own copy of the parameters so the packing can never go
//! stale.
//!
//! Every stage is optional: a stage whose widths the packed kernels do not take (`None`) runs
//! the candle composition instead, so any [`crate::NetConfig`] can be packed.

use super::encoder::EncoderWeights;
use super::gemm::{Isa, PackedRhs};

/// A bias-free linear layer / 1x1 convolution with its BatchNorm folded: the weight packed with
/// the BN scale per output column, and the BN shift as the bias.
pub(crate) struct PackedBn {
    pub rhs: PackedRhs,
    /// `[out]`.
    pub shift: Vec<f32>,
}

/// The T-Net's three 1x1 convolutions (64, 128, 1024 outputs) with their biases; its three
/// fully connected layers stay in candle (a `[batch, 1024]` input is tiny).
pub(crate) struct TNetPacked {
    pub conv: [(PackedRhs, Vec<f32>); 2],
    /// conv3 `[1024, 128]`, bias applied after the max pool.
    pub conv3: PackedRhs,
}

/// NetVLADLoupe's eval weights without the hidden projection (that one is read in place from
/// the model: 64 MiB at paper size, never copied). BatchNorms as `(scale, shift)`.
pub(crate) struct VladPacked {
    /// `cluster_weights * bn1 scale`, packed `[emb, K16]` with `K16 = K` rounded up to 16
    /// (padding columns are zero).
    pub cluster: PackedRhs,
    /// bn1 shift `[K16]`; padding columns hold `-inf` so their soft assignment is 0.
    pub cluster_shift: Vec<f32>,
    /// Clusters `K`.
    pub clusters: usize,
    /// `cluster_weights2`, `[emb, K]` row-major.
    pub w2: Vec<f32>,
    /// bn2 `(scale, shift)`, `[out]` each.
    pub bn2: (Vec<f32>, Vec<f32>),
    /// `gating_weights`, `[out, out]` row-major.
    pub gating: Vec<f32>,
    /// Gating BN `(scale, shift)`, `[out]` each.
    pub gating_bn: (Vec<f32>, Vec<f32>),
}

/// Every packed stage of one network, for one level.
pub(crate) struct PackedWeights {
    pub level: Isa,
    pub conv1: Option<PackedBn>,
    pub tnet: Option<TNetPacked>,
    /// One per encoder layer; `None` when the encoder sizes are not supported.
    pub encoder: Option<Vec<EncoderWeights>>,
    pub conv2: Option<PackedBn>,
    pub vlad: Option<VladPacked>,
}

impl PackedWeights {
    /// Bytes held by the packed matrices (the small vectors are not counted).
    pub fn packed_bytes(&self) -> usize {
        let bn = |p: &Option<PackedBn>| p.as_ref().map_or(0, |p| p.rhs.bytes());
        bn(&self.conv1)
            + bn(&self.conv2)
            + self.tnet.as_ref().map_or(0, |t| {
                t.conv[0].0.bytes() + t.conv[1].0.bytes() + t.conv3.bytes()
            })
            + self.encoder.as_ref().map_or(0, |e| {
                e.iter()
                    .map(|l| l.qkv.bytes() + l.out.bytes() + l.ff1.bytes() + l.ff2.bytes())
                    .sum()
            })
            + self.vlad.as_ref().map_or(0, |v| v.cluster.bytes())
    }
}
