//! The loss and gradients of one training step on a loaded batch: one forward and backward
//! pass over the whole batch, or multi-staged backpropagation ([`multi_staged_backward`]) in
//! chunks of `batch.split_size` clouds when the config asks for it.
//!
//! Multi-staged steps, exactly:
//! - chunk `c` of the step runs `forward_train` with the dropout key [`chunk_key`]`(step_key,
//!   c)` in both passes, so its embeddings in the gradient pass are those the loss saw;
//! - BatchNorm uses each chunk's batch statistics (MinkLoc3Dv2 does the same); the running
//!   statistics and counters that the embedding pass updated are restored before the gradient
//!   pass, so each chunk updates them once, as one-pass training does once per step;
//! - with one chunk (`split_size >= batch`) the gradients equal one-pass backpropagation with
//!   the key `chunk_key(step_key, 0)` (test `multi_stage_step.rs`).

use std::cell::Cell;
use std::collections::BTreeSet;

use candle_core::Tensor;
use candle_core::backprop::GradStore;

use super::batch::PairRelations;
use super::config::TrainConfig;
use super::error::{Result, TrainError};
use super::loss::step_loss;
use super::model::TrainableModel;
use super::multi_stage::multi_staged_backward;

/// Chunks per step a multi-staged step may have (the chunk index lives in the low 16 bits of
/// the dropout key).
pub const MAX_CHUNKS_PER_STEP: usize = 1 << 16;

/// The dropout key of chunk `chunk` of the step with key `step_key` in a multi-staged step
/// (distinct for every (step, chunk) of a run).
pub fn chunk_key(step_key: u64, chunk: usize) -> u64 {
    (step_key << 16) | (chunk as u64 & 0xFFFF)
}

/// The loss value and the gradients of the trainable vars for a step's `cells`
/// `[clouds, n_cells, 12]` whose pairs relate as `relations` (in-batch losses), one-pass or
/// multi-staged as `config.batch.split_size` says. `step_key` keys the dropout masks.
pub fn step_gradients<M: TrainableModel + ?Sized>(
    model: &M,
    cells: &Tensor,
    relations: Option<&PairRelations>,
    config: &TrainConfig,
    step_key: u64,
) -> Result<(f64, GradStore)> {
    let clouds = cells.dim(0)?;
    let loss_of = |desc: &Tensor| step_loss(desc, relations, &config.batch, &config.loss);
    let Some(split) = config.batch.split_size else {
        let desc = model.forward_train(cells, step_key)?;
        let loss = loss_of(&desc)?;
        let value = f64::from(loss.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?);
        let grads = loss.backward()?;
        return Ok((value, grads));
    };
    let split = split.max(1);
    if clouds.div_ceil(split) > MAX_CHUNKS_PER_STEP {
        return Err(TrainError::Dataset(format!(
            "{clouds} clouds in chunks of {split} make more than {MAX_CHUNKS_PER_STEP} chunks"
        )));
    }
    let trainable = model.trainable_vars();
    let names: BTreeSet<&str> = trainable.iter().map(|(n, _)| n.as_str()).collect();
    // The buffers (running statistics) and counters as they were before the step.
    let buffers: Vec<(candle_core::Var, Tensor)> = model
        .state_vars()
        .into_iter()
        .filter(|(n, _)| !names.contains(n.as_str()))
        .map(|(_, v)| {
            let before = v.as_tensor().copy()?;
            Ok((v, before))
        })
        .collect::<candle_core::Result<_>>()?;
    let counters = model.state_counters();
    let restored = Cell::new(false);
    let vars: Vec<candle_core::Var> = trainable.into_iter().map(|(_, v)| v).collect();
    let embed = |range: std::ops::Range<usize>, graph: bool| -> candle_core::Result<Tensor> {
        if graph && !restored.get() {
            // The gradient pass begins: undo the embedding pass's buffer updates.
            for (v, before) in &buffers {
                v.set(before)?;
            }
            model
                .set_state_counters(&counters)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            restored.set(true);
        }
        let x = cells.narrow(0, range.start, range.len())?;
        model
            .forward_train(&x, chunk_key(step_key, range.start / split))
            .map_err(|e| candle_core::Error::Msg(e.to_string()))
    };
    let loss = |desc: &Tensor| -> candle_core::Result<Tensor> { loss_of(desc) };
    Ok(multi_staged_backward(clouds, split, &vars, embed, loss)?)
}
