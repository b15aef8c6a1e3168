//! Checkpoints: one safetensors file holding the model's tensors (`model.<name>`, BatchNorm
//! running statistics included), the optimiser moments (`optim.m.<name>`, `optim.v.<name>`),
//! the model's integer counters (`counter.<name>`, i64 scalars: BatchNorm `num_batches_tracked`;
//! absent in checkpoints written before they were kept, which leave the model's counters as they
//! are), the latent cache of hard negative mining (`latent_cache [n_items, dim]`, when active) and,
//! in the metadata under [`STATE_METADATA_KEY`], the [`TrainState`] as JSON (epoch, step,
//! schedule, RNG position, per-Var optimiser step counts). Written atomically.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::error::{Result, TrainError};
use super::mining::LatentCache;
use super::model::TrainableModel;
use super::optim::Optimizer;
use super::trainer::ValidationScore;

/// Metadata key of the [`TrainState`] JSON.
pub const STATE_METADATA_KEY: &str = "ndt_train_state";

/// Name prefix of the model's counters in a checkpoint.
const COUNTER_PREFIX: &str = "counter.";

/// Format version of [`TrainState`].
pub const STATE_FORMAT: u32 = 1;

/// Where a run stands: everything besides tensors that an exact resume needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// [`STATE_FORMAT`].
    pub format: u32,
    /// The 0-based epoch to continue with.
    pub epoch: usize,
    /// The next 0-based step within `epoch` (all random choices are keyed by
    /// `(seed, epoch, step)`, so this is also the RNG state).
    pub step: usize,
    /// Optimiser steps done over the whole run.
    pub global_step: usize,
    /// The run's seed (`TrainConfig::seed`).
    pub seed: u64,
    /// Learning rate of `epoch` (informative; recomputed from the schedule).
    pub lr: f64,
    /// Training wall time of all sessions so far, seconds.
    pub elapsed_s: f64,
    /// Sum and count of the step losses of `epoch` so far (for the epoch mean).
    pub epoch_loss_sum: f64,
    /// See `epoch_loss_sum`.
    pub epoch_loss_count: usize,
    /// Steps of `epoch` skipped so far because every tuple was dropped.
    pub epoch_empty_steps: usize,
    /// Optimiser steps per Var (torch semantics: bias correction per parameter).
    pub optimizer_steps: BTreeMap<String, u64>,
    /// Whether the file holds a latent cache.
    pub has_latent_cache: bool,
    /// Whether the run is complete.
    pub finished: bool,
    /// The best validation so far, whose weights are `best.safetensors` (absent in checkpoints
    /// written before the best was kept, and in runs without validation).
    #[serde(default)]
    pub best: Option<BestValidation>,
}

/// The validation with the highest Recall@1 of a run (the first of equal ones) and where it
/// was taken.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BestValidation {
    /// The epoch validated (0-based; a validation at the end of an interrupted session has the
    /// epoch it interrupted).
    pub epoch: usize,
    /// Optimiser steps done when it was taken.
    pub global_step: usize,
    /// Its recall.
    pub score: ValidationScore,
}

impl TrainState {
    /// The state of a fresh run.
    pub fn fresh(seed: u64, lr: f64) -> Self {
        Self {
            format: STATE_FORMAT,
            epoch: 0,
            step: 0,
            global_step: 0,
            seed,
            lr,
            elapsed_s: 0.0,
            epoch_loss_sum: 0.0,
            epoch_loss_count: 0,
            epoch_empty_steps: 0,
            optimizer_steps: BTreeMap::new(),
            has_latent_cache: false,
            finished: false,
            best: None,
        }
    }
}

/// Writes `bytes` to `path` atomically ([`ndt_fs::write`]: a unique temporary file in the same
/// directory, synced, renamed over `path`, the directory synced).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(ndt_fs::write(path, bytes)?)
}

/// Saves a checkpoint of `model`, `optimizer`, `state` and `cache` to `path` (atomic).
pub fn save_checkpoint<M: TrainableModel + ?Sized>(
    path: &Path,
    model: &M,
    optimizer: &Optimizer,
    state: &TrainState,
    cache: Option<&LatentCache>,
) -> Result<()> {
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (name, var) in model.state_vars() {
        tensors.push((
            format!("model.{name}"),
            var.as_detached_tensor().to_device(&Device::Cpu)?,
        ));
    }
    for (name, n) in model.state_counters() {
        tensors.push((
            format!("{COUNTER_PREFIX}{name}"),
            Tensor::new(n, &Device::Cpu)?,
        ));
    }
    let (moments, steps) = optimizer.state()?;
    for (name, t) in moments {
        tensors.push((name, t.to_device(&Device::Cpu)?));
    }
    if let Some(cache) = cache {
        let t = Tensor::from_slice(&cache.rows, (cache.len(), cache.dim), &Device::Cpu)?;
        tensors.push(("latent_cache".into(), t));
    }
    let mut state = state.clone();
    state.optimizer_steps = steps;
    state.has_latent_cache = cache.is_some();
    let json = serde_json::to_string(&state).map_err(|e| bad(e.to_string()))?;
    let meta = HashMap::from([(STATE_METADATA_KEY.to_string(), json)]);
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let bytes = safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
        .map_err(|e| bad(e.to_string()))?;
    write_atomic(path, &bytes)
}

/// Reads only the [`TrainState`] of a checkpoint.
pub fn read_state(path: &Path) -> Result<TrainState> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    state_from_bytes(path, &bytes)
}

fn state_from_bytes(path: &Path, bytes: &[u8]) -> Result<TrainState> {
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
    let json = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(STATE_METADATA_KEY))
        .ok_or_else(|| {
            bad(format!(
                "no {STATE_METADATA_KEY} metadata: not a training checkpoint"
            ))
        })?;
    let state: TrainState = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
    if state.format != STATE_FORMAT {
        return Err(bad(format!(
            "state format {} (this build reads {STATE_FORMAT})",
            state.format
        )));
    }
    Ok(state)
}

/// Restores `model` and `optimizer` from a checkpoint; returns the state and the latent cache.
/// Fails, naming the tensor, if anything is missing or mis-shaped.
pub fn load_checkpoint<M: TrainableModel + ?Sized>(
    path: &Path,
    model: &M,
    optimizer: &mut Optimizer,
) -> Result<(TrainState, Option<LatentCache>)> {
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let state = state_from_bytes(path, &bytes)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    // Check everything before changing anything.
    let vars = model.state_vars();
    for (name, var) in &vars {
        let key = format!("model.{name}");
        let t = tensors
            .get(&key)
            .ok_or_else(|| bad(format!("missing {key}")))?;
        if t.dims() != var.dims() {
            return Err(bad(format!(
                "{key} is {:?}, model has {:?}",
                t.dims(),
                var.dims()
            )));
        }
    }
    let mut counters = BTreeMap::new();
    for (key, t) in &tensors {
        if let Some(name) = key.strip_prefix(COUNTER_PREFIX) {
            let v = match t.elem_count() {
                1 => t
                    .flatten_all()?
                    .to_dtype(candle_core::DType::I64)?
                    .to_vec1::<i64>()?[0],
                _ => return Err(bad(format!("{key} is {:?}, not a scalar", t.dims()))),
            };
            counters.insert(name.to_string(), v);
        }
    }
    let known = model.state_counters();
    if let Some(name) = counters.keys().find(|k| !known.contains_key(*k)) {
        return Err(bad(format!(
            "{COUNTER_PREFIX}{name}: the model has no such counter"
        )));
    }
    for (name, var) in &vars {
        var.set(&tensors[&format!("model.{name}")].to_device(var.device())?)?;
    }
    model.set_state_counters(&counters)?;
    optimizer
        .load_state(&tensors, &state.optimizer_steps)
        .map_err(bad)?;
    let cache = if state.has_latent_cache {
        let t = tensors
            .get("latent_cache")
            .ok_or_else(|| bad("missing latent_cache".into()))?;
        let (_, dim) = t.dims2()?;
        Some(LatentCache {
            dim,
            rows: t.flatten_all()?.to_vec1()?,
        })
    } else {
        None
    };
    Ok((state, cache))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint written before the best validation was kept (no `best` key in its state)
    /// still reads, with no best; a state with one round-trips it.
    #[test]
    fn states_without_a_best_validation_still_read() {
        let mut state = TrainState::fresh(7, 1e-3);
        let mut old = serde_json::to_value(&state).expect("serialise");
        old.as_object_mut().expect("object").remove("best");
        let read: TrainState = serde_json::from_value(old).expect("an older state reads");
        assert_eq!(read, state);
        state.best = Some(BestValidation {
            epoch: 2,
            global_step: 30,
            score: ValidationScore {
                recall_at_1: 81.5,
                recall_at_1_percent: 90.0,
            },
        });
        let text = serde_json::to_string(&state).expect("serialise");
        assert_eq!(
            serde_json::from_str::<TrainState>(&text).expect("reads"),
            state
        );
    }
}
