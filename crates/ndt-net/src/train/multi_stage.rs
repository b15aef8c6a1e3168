//! Multi-staged backpropagation (Revaud et al., "Learning with Average Precision"; MinkLoc3Dv2's
//! trainer): the gradients of a loss over a batch too large for one autograd graph, with memory
//! bounded by the chunk size.
//!
//! 1. Embed the whole batch chunk by chunk with no graph (`embed(range, false)`).
//! 2. Make the embeddings `[n, dim]` a leaf, compute the loss and `dL/dx` for all of them.
//! 3. Embed each chunk again WITH a graph (`embed(range, true)`) and backpropagate that chunk's
//!    rows of `dL/dx` (the surrogate `sum(x_chunk * dL/dx_chunk)` has exactly that gradient),
//!    summing the gradients of `vars` over the chunks.
//!
//! The result equals one-pass backpropagation whenever an embedding does not depend on the
//! other rows of its forward (no dropout randomness differing between passes, no BatchNorm batch
//! statistics): the caller decides how BatchNorm behaves in the two passes (`graph` says which
//! pass runs) and documents it.

use std::ops::Range;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// The loss value and the gradients of `vars` (summed over the chunks) of `loss(embed(0..n))`,
/// by multi-staged backpropagation in chunks of `chunk` rows. `embed(range, graph)` returns the
/// embeddings `[range.len(), dim]` of those batch rows (with an autograd graph when `graph`).
pub fn multi_staged_backward<E, L>(
    n: usize,
    chunk: usize,
    vars: &[Var],
    embed: E,
    loss: L,
) -> Result<(f64, GradStore)>
where
    E: Fn(Range<usize>, bool) -> Result<Tensor>,
    L: Fn(&Tensor) -> Result<Tensor>,
{
    if n == 0 || chunk == 0 {
        candle_core::bail!("multi-staged backpropagation of {n} rows in chunks of {chunk}");
    }
    let chunks: Vec<Range<usize>> = (0..n)
        .step_by(chunk)
        .map(|s| s..(s + chunk).min(n))
        .collect();
    // Stage 1: every embedding, no graph.
    let parts = chunks
        .iter()
        .map(|r| embed(r.clone(), false).map(|t| t.detach()))
        .collect::<Result<Vec<_>>>()?;
    let all = Tensor::cat(&parts, 0)?;
    if all.dim(0)? != n {
        candle_core::bail!("the chunks embedded {} rows, expected {n}", all.dim(0)?);
    }
    // Stage 2: the loss and its gradient with respect to the embeddings.
    let leaf = Var::from_tensor(&all)?;
    let value = loss(leaf.as_tensor())?;
    let loss_value = value
        .to_dtype(candle_core::DType::F64)?
        .to_scalar::<f64>()?;
    let d_embeddings = value.backward()?.remove(leaf.as_tensor()).ok_or_else(|| {
        candle_core::Error::Msg("the loss does not depend on the embeddings".into())
    })?;
    // Stage 3: each chunk again with a graph, its rows of dL/dx backpropagated; only the vars'
    // gradients are kept between chunks.
    let mut total = GradStore::default();
    for r in &chunks {
        let x = embed(r.clone(), true)?;
        let upstream = d_embeddings.narrow(0, r.start, r.len())?.detach();
        let surrogate = (x * upstream)?.sum_all()?;
        let grads = surrogate.backward()?;
        let mut kept = GradStore::default();
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                kept.insert(v.as_tensor(), g.detach());
            }
        }
        total.extend(kept)?;
    }
    Ok((loss_value, total))
}
