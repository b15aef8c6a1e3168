//! What training needs from a network ([`TrainableModel`], implemented for
//! [`crate::NdtTransformer`]), and eval-mode descriptors of a whole [`CloudSource`].

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor, Var};
use rayon::prelude::*;

use super::error::{Result, TrainError};
use super::mining::Descriptors;
use super::source::CloudSource;

/// A network that can be trained: named Vars, a train-mode and an eval-mode forward.
pub trait TrainableModel {
    /// The Vars the optimiser updates, by name.
    fn trainable_vars(&self) -> Vec<(String, Var)>;

    /// Every tensor a checkpoint must hold (trainable Vars AND state such as BatchNorm running
    /// statistics), by name.
    fn state_vars(&self) -> Vec<(String, Var)>;

    /// Train-mode descriptors `[batch, dim]` of cells `[batch, n_cells, 12]` with the autograd
    /// graph (BatchNorm batch statistics, running statistics updated, dropout). `step_key` is
    /// unique per training step and identical after a resume: dropout masks must be a function
    /// of it (and of the model's own seed) for runs to be reproducible.
    fn forward_train(&self, cells: &Tensor, step_key: u64) -> Result<Tensor>;

    /// Eval-mode descriptors `[batch, dim]` (no dropout, running statistics, no graph needed).
    fn forward_eval(&self, cells: &Tensor) -> Result<Tensor>;

    /// The device of the Vars.
    fn device(&self) -> &Device;

    /// Cells per cloud the model expects.
    fn n_cells(&self) -> usize;

    /// Writes the final weights (in the model's own loadable format) to `path`, atomically.
    fn save_weights(&self, path: &Path) -> Result<()>;

    /// Integer state a checkpoint must carry besides the Vars (e.g. BatchNorm's
    /// `num_batches_tracked`, which the final weights record), by name. Default: none.
    fn state_counters(&self) -> BTreeMap<String, i64> {
        BTreeMap::new()
    }

    /// Restores counters saved from [`Self::state_counters`] (the caller passes only names
    /// that [`Self::state_counters`] lists). Default: nothing to restore.
    fn set_state_counters(&self, _counters: &BTreeMap<String, i64>) -> Result<()> {
        Ok(())
    }
}

impl TrainableModel for crate::NdtTransformer {
    fn trainable_vars(&self) -> Vec<(String, Var)> {
        self.trainable()
            .into_iter()
            .map(|(n, v)| (n.to_string(), v.clone()))
            .collect()
    }

    fn state_vars(&self) -> Vec<(String, Var)> {
        self.named_tensors()
            .iter()
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect()
    }

    fn forward_train(&self, cells: &Tensor, step_key: u64) -> Result<Tensor> {
        self.set_train_steps(step_key);
        Ok(crate::NdtTransformer::forward_train(self, cells)?)
    }

    fn forward_eval(&self, cells: &Tensor) -> Result<Tensor> {
        Ok(self.forward_t(cells, false)?)
    }

    fn device(&self) -> &Device {
        crate::NdtTransformer::device(self)
    }

    fn n_cells(&self) -> usize {
        self.config().n_cells
    }

    fn save_weights(&self, path: &Path) -> Result<()> {
        Ok(self.save(path)?)
    }

    fn state_counters(&self) -> BTreeMap<String, i64> {
        self.num_batches_tracked()
    }

    fn set_state_counters(&self, counters: &BTreeMap<String, i64>) -> Result<()> {
        Ok(self.set_num_batches_tracked(counters)?)
    }
}

/// Loads clouds `items` of `source` in parallel (rayon) into one row-major buffer
/// `[items.len(), n_cells, 12]`; `edit(slot, cells)` may change each cloud (augmentation).
pub fn load_batch<F>(source: &dyn CloudSource, items: &[usize], edit: F) -> Result<Vec<f32>>
where
    F: Fn(usize, &mut [f32]) + Sync,
{
    let per = source.n_cells() * 12;
    let clouds: Vec<Vec<f32>> = items
        .par_iter()
        .enumerate()
        .map(|(slot, &item)| {
            let mut cells = source.load_cells(item)?;
            if cells.len() != per {
                return Err(TrainError::Source {
                    item,
                    message: format!("{} values, expected {per}", cells.len()),
                });
            }
            edit(slot, &mut cells);
            Ok(cells)
        })
        .collect::<Result<_>>()?;
    Ok(clouds.concat())
}

/// Eval-mode descriptors of every cloud of `source`, `batch` clouds per forward; the next
/// batch is loaded on a background thread while the current one runs.
pub fn describe_all<M: TrainableModel + ?Sized>(
    model: &M,
    source: &dyn CloudSource,
    batch: usize,
) -> Result<Descriptors> {
    let n = source.len();
    let n_cells = source.n_cells();
    if n_cells != model.n_cells() {
        return Err(TrainError::Dataset(format!(
            "clouds have {n_cells} cells, the model expects {}",
            model.n_cells()
        )));
    }
    let batch = batch.max(1);
    let starts: Vec<usize> = (0..n).step_by(batch).collect();
    let mut rows = Vec::new();
    let mut dim = 0;
    std::thread::scope(|s| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<(usize, Vec<f32>)>>(2);
        s.spawn(move || {
            for &start in &starts {
                let items: Vec<usize> = (start..(start + batch).min(n)).collect();
                let r = load_batch(source, &items, |_, _| {}).map(|c| (items.len(), c));
                let failed = r.is_err();
                if tx.send(r).is_err() || failed {
                    break;
                }
            }
        });
        for msg in rx {
            let (count, cells) = msg?;
            let x = Tensor::from_vec(cells, (count, n_cells, 12), model.device())?;
            let y = model.forward_eval(&x)?.detach();
            dim = y.dim(1)?;
            rows.extend(y.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(())
    })?;
    Ok(Descriptors { dim, rows })
}
