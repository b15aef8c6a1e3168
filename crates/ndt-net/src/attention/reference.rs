//! Plain candle reference: materialises the `[batch, heads, nq, nk]` scores, `candle_nn`
//! softmax, the dense dropout multiplier of [`super::mask`] (same mask as the fused op).

use candle_core::{D, Result, Tensor};

use super::AttentionDropout;
use super::mask::DropoutPlan;
use super::op::check_inputs;

/// See [`super::reference_attention`].
pub(crate) fn reference(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    dropout: &AttentionDropout,
) -> Result<Tensor> {
    let dims = check_inputs(q, k, v)?;
    let plan = DropoutPlan::new(dropout)?;
    let q = q.contiguous()?;
    let kt = k.contiguous()?.t()?;
    let v = v.contiguous()?;
    let scores = (q.matmul(&kt)? * f64::from(dims.scale()))?;
    let probs = candle_nn::ops::softmax(&scores, D::Minus1)?;
    let probs = if plan.active {
        let m = plan.dense_multiplier(dims.batch, dims.heads, dims.nq, dims.nk);
        let m = Tensor::from_vec(m, (dims.batch, dims.heads, dims.nq, dims.nk), q.device())?;
        probs.mul(&m)?
    } else {
        probs
    };
    probs.matmul(&v)
}
