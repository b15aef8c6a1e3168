//! The training loop: epochs of planned steps, loaded ahead on a background thread, one
//! forward/backward/update per step, checkpoints, metrics, validation, final weights and plot.
//!
//! A run directory holds:
//!
//! | file | what |
//! |---|---|
//! | `config.toml` | the full [`TrainConfig`] of the run |
//! | `checkpoints/latest.safetensors` | the last checkpoint (every `checkpoint.every_steps` steps and every epoch) |
//! | `checkpoints/epoch-NNN.safetensors` | per-epoch copies when `checkpoint.keep_epochs` |
//! | `metrics.jsonl` | one JSON line per step and per epoch ([`super::metrics`]) |
//! | `plot.png` | loss and validation recall ([`super::plot`]) |
//! | `weights.safetensors` | the final model ([`TrainableModel::save_weights`]) |
//! | `best.safetensors` | the model at the best validation Recall@1 so far (with validation) |
//! | `summary.json` | the [`TrainSummary`] |

use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::augment::augment_cells;
use super::batch::{EpochPlan, StepPlan, plan_epoch, plan_step};
use super::checkpoint::{
    BestValidation, TrainState, load_checkpoint, save_checkpoint, write_atomic,
};
use super::config::TrainConfig;
use super::error::{Result, TrainError};
use super::metrics::{self, EpochRecord, MetricsWriter, Record, StepRecord};
use super::mining::{Descriptors, LatentCache};
use super::model::{TrainableModel, describe_all, load_batch};
use super::optim::Optimizer;
use super::plot::plot_metrics;
use super::rng::{self, Purpose};
use super::source::{CloudSource, TrainingSource};
use super::step::step_gradients;

/// Validation recall, in percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationScore {
    /// Average Recall@1 (%).
    pub recall_at_1: f64,
    /// Average Recall@1% (%).
    pub recall_at_1_percent: f64,
}

/// The score function of a validation: eval-mode descriptors of `clouds` (in their order) to
/// recall.
pub type ScoreFn<'a> = Box<dyn FnMut(&Descriptors) -> Result<ValidationScore> + 'a>;

/// Validation on evaluation sets: the clouds to describe and a function from their descriptors
/// (in `clouds` order) to recall (e.g. the official protocol of `ndt-eval`).
pub struct Validation<'a> {
    /// The evaluation clouds (databases and queries of every run, in an order `score` knows).
    pub clouds: &'a dyn CloudSource,
    /// Descriptors `[clouds.len(), dim]` to recall.
    pub score: ScoreFn<'a>,
}

/// Receives progress events (the xtask draws a progress bar from them).
pub trait TrainObserver {
    /// The run starts (or resumes) at `state`.
    fn run_start(&mut self, _state: &TrainState, _config: &TrainConfig) {}
    /// An epoch starts with `steps` steps, continuing at `first_step`.
    fn epoch_start(&mut self, _epoch: usize, _steps: usize, _first_step: usize) {}
    /// A step is done.
    fn step(&mut self, _record: &StepRecord) {}
    /// An epoch is done (validation included).
    fn epoch_end(&mut self, _record: &EpochRecord) {}
    /// Something worth telling (cache refresh, checkpoint, warning).
    fn message(&mut self, _text: &str) {}
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl TrainObserver for NoObserver {}

/// How to run (not part of the run's identity, unlike [`TrainConfig`]).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The run directory (created if missing).
    pub run_dir: PathBuf,
    /// Continue from `checkpoints/latest.safetensors`; without it, a directory that already has
    /// a checkpoint is refused.
    pub resume: bool,
    /// Stop this session after this many steps, as an interruption would (tests).
    pub stop_after_steps: Option<usize>,
    /// Use the fused in-place CPU optimiser update (default true).
    pub fused_optimizer: bool,
}

impl RunOptions {
    /// A fresh run in `run_dir`.
    pub fn new(run_dir: impl Into<PathBuf>) -> Self {
        Self {
            run_dir: run_dir.into(),
            resume: false,
            stop_after_steps: None,
            fused_optimizer: true,
        }
    }
}

/// The files of a run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunPaths {
    /// `config.toml`.
    pub config: PathBuf,
    /// `checkpoints/`.
    pub checkpoints: PathBuf,
    /// `checkpoints/latest.safetensors`.
    pub latest: PathBuf,
    /// `metrics.jsonl`.
    pub metrics: PathBuf,
    /// `plot.png`.
    pub plot: PathBuf,
    /// `weights.safetensors`.
    pub weights: PathBuf,
    /// `best.safetensors`.
    pub best: PathBuf,
    /// `summary.json`.
    pub summary: PathBuf,
}

impl RunPaths {
    /// The paths inside `run_dir`.
    pub fn new(run_dir: &Path) -> Self {
        let checkpoints = run_dir.join("checkpoints");
        Self {
            config: run_dir.join("config.toml"),
            latest: checkpoints.join("latest.safetensors"),
            checkpoints,
            metrics: run_dir.join("metrics.jsonl"),
            plot: run_dir.join("plot.png"),
            weights: run_dir.join("weights.safetensors"),
            best: run_dir.join("best.safetensors"),
            summary: run_dir.join("summary.json"),
        }
    }
}

/// How a session ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Every epoch done.
    pub finished: bool,
    /// Why the session stopped early (`None` when finished).
    pub stopped: Option<String>,
    /// Epochs completed.
    pub epochs_completed: usize,
    /// Optimiser steps over the run.
    pub global_step: usize,
    /// Loss of the last step.
    pub last_loss: Option<f64>,
    /// Last validation.
    pub last_validation: Option<ValidationScore>,
    /// The best validation of the run (its weights: `best.safetensors`).
    #[serde(default)]
    pub best_validation: Option<BestValidation>,
    /// Training wall time of the run, seconds.
    pub elapsed_s: f64,
    /// Mean wall time of this session's steps (forward, backward, update), seconds.
    pub mean_step_s: Option<f64>,
}

/// The fields of a config that may change between a run and its resume (they do not change
/// any result): epochs, wall-time limit, checkpoint, loader and validation settings.
fn identity(config: &TrainConfig) -> TrainConfig {
    let d = TrainConfig::default();
    TrainConfig {
        epochs: d.epochs,
        max_wall_time_s: None,
        checkpoint: d.checkpoint,
        loader: d.loader,
        validation: d.validation,
        ..config.clone()
    }
}

/// A loaded batch.
struct Loaded {
    plan: StepPlan,
    /// `[clouds, n_cells, 12]` row-major.
    cells: Vec<f32>,
}

/// Plans and loads steps `first..end` of `epoch` (augmentation included) in order.
fn load_step(
    source: &dyn TrainingSource,
    config: &TrainConfig,
    epoch: &EpochPlan,
    step: usize,
    cache: Option<&LatentCache>,
) -> Result<Loaded> {
    let plan = plan_step(source, config, epoch, step, cache);
    let items = plan.items();
    let cells = load_batch(source, &items, |slot, cells| {
        if config.augment.enabled {
            let mut r = rng::stream(config.seed, Purpose::Augment, epoch.epoch, step, slot);
            augment_cells(cells, &config.augment, &mut r);
        }
    })?;
    Ok(Loaded { plan, cells })
}

/// Everything the loop mutates.
struct Run<'a, M: TrainableModel + ?Sized> {
    model: &'a M,
    source: &'a dyn TrainingSource,
    config: &'a TrainConfig,
    options: &'a RunOptions,
    paths: RunPaths,
    optimizer: Optimizer,
    state: TrainState,
    cache: Option<LatentCache>,
    metrics: MetricsWriter,
    session_start: Instant,
    base_elapsed_s: f64,
    session_steps: usize,
    session_step_s: f64,
    last_loss: Option<f64>,
    last_validation: Option<ValidationScore>,
    warned_grads: bool,
}

impl<M: TrainableModel + ?Sized> Run<'_, M> {
    fn elapsed_s(&self) -> f64 {
        self.base_elapsed_s + self.session_start.elapsed().as_secs_f64()
    }

    fn stop_reason(&self) -> Option<String> {
        if let Some(n) = self.options.stop_after_steps
            && self.session_steps >= n
        {
            return Some(format!("stopped after {n} steps of this session"));
        }
        if let Some(t) = self.config.max_wall_time_s
            && self.elapsed_s() >= t
        {
            return Some(format!("training time limit of {t} s reached"));
        }
        None
    }

    fn checkpoint(&mut self, observer: &mut dyn TrainObserver) -> Result<()> {
        self.state.elapsed_s = self.elapsed_s();
        save_checkpoint(
            &self.paths.latest,
            self.model,
            &self.optimizer,
            &self.state,
            self.cache.as_ref(),
        )?;
        observer.message(&format!(
            "checkpoint: epoch {} step {} (global {})",
            self.state.epoch, self.state.step, self.state.global_step
        ));
        Ok(())
    }

    fn validate(
        &mut self,
        validation: Option<&mut Validation<'_>>,
    ) -> Result<(Option<ValidationScore>, f64)> {
        let Some(v) = validation else {
            return Ok((None, 0.0));
        };
        let t = Instant::now();
        let desc = describe_all(self.model, v.clouds, self.config.validation.batch)?;
        let score = (v.score)(&desc)?;
        self.last_validation = Some(score);
        // Strictly better: the first of equal scores stays. The weights are written before any
        // checkpoint records them as the best, so a kill in between leaves a best file that
        // the replayed (deterministic) steps write again.
        if self
            .state
            .best
            .is_none_or(|b| score.recall_at_1 > b.score.recall_at_1)
        {
            self.model.save_weights(&self.paths.best)?;
            self.state.best = Some(BestValidation {
                epoch: self.state.epoch,
                global_step: self.state.global_step,
                score,
            });
        }
        Ok((Some(score), t.elapsed().as_secs_f64()))
    }

    /// One optimiser step on a loaded batch; returns its record (None when the batch was empty).
    fn train_step(
        &mut self,
        batch: Loaded,
        wait_s: f64,
        lr: f64,
        observer: &mut dyn TrainObserver,
    ) -> Result<Option<StepRecord>> {
        let plan = batch.plan;
        if plan.tuples.is_empty() {
            self.state.epoch_empty_steps += 1;
            self.state.step += 1;
            return Ok(None);
        }
        let t = Instant::now();
        let n_clouds = plan.items().len();
        let n_cells = self.source.n_cells();
        let x = Tensor::from_vec(batch.cells, (n_clouds, n_cells, 12), self.model.device())?;
        let (loss_value, grads) = step_gradients(
            self.model,
            &x,
            plan.relations.as_ref(),
            self.config,
            self.state.global_step as u64,
        )?;
        drop(x);
        let report = self.optimizer.step(&grads, lr)?;
        drop(grads);
        if !self.warned_grads {
            self.warned_grads = true;
            if !report.without_grad.is_empty() {
                observer.message(&format!(
                    "warning: {} trainable tensors received no gradient: {}",
                    report.without_grad.len(),
                    report.without_grad.join(", ")
                ));
            }
        }
        let step_s = t.elapsed().as_secs_f64();
        self.session_steps += 1;
        self.session_step_s += step_s;
        self.last_loss = Some(loss_value);
        self.state.global_step += 1;
        self.state.epoch_loss_sum += loss_value;
        self.state.epoch_loss_count += 1;
        let record = StepRecord {
            epoch: plan.epoch,
            step: plan.step,
            global_step: self.state.global_step,
            loss: loss_value,
            lr,
            tuples: plan.tuples.len(),
            hard_negatives: plan.hard_negatives,
            step_s,
            wait_s,
            elapsed_s: self.elapsed_s(),
        };
        self.state.step += 1;
        self.metrics.write(&Record::Step(record.clone()))?;
        Ok(Some(record))
    }

    /// Runs the steps `state.step..end` of an epoch with the batches prefetched on a background
    /// thread; returns why the session must stop, if it must.
    fn run_segment(
        &mut self,
        eplan: &EpochPlan,
        end: usize,
        lr: f64,
        observer: &mut dyn TrainObserver,
    ) -> Result<Option<String>> {
        let first = self.state.step;
        let (source, config) = (self.source, self.config);
        let cache = self.cache.clone();
        std::thread::scope(|s| {
            let (tx, rx) = sync_channel::<Result<Loaded>>(config.loader.prefetch.max(1));
            let cache_ref = cache.as_ref();
            s.spawn(move || {
                for step in first..end {
                    let r = load_step(source, config, eplan, step, cache_ref);
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        break;
                    }
                }
            });
            for _ in first..end {
                let t = Instant::now();
                let batch = rx.recv().map_err(|_| {
                    TrainError::Dataset("the loader thread stopped unexpectedly".into())
                })??;
                let wait_s = t.elapsed().as_secs_f64();
                if let Some(record) = self.train_step(batch, wait_s, lr, observer)? {
                    observer.step(&record);
                }
                let every = config.checkpoint.every_steps;
                let reason = self.stop_reason();
                if reason.is_some() || (every > 0 && self.state.global_step.is_multiple_of(every)) {
                    self.checkpoint(observer)?;
                }
                if reason.is_some() {
                    return Ok(reason);
                }
            }
            Ok(None)
        })
    }

    fn epoch_record(
        &self,
        eplan: &EpochPlan,
        lr: f64,
        score: Option<ValidationScore>,
        validation_s: f64,
    ) -> EpochRecord {
        EpochRecord {
            epoch: eplan.epoch,
            global_step: self.state.global_step,
            mean_loss: self.state.epoch_loss_sum / self.state.epoch_loss_count.max(1) as f64,
            lr,
            steps: eplan.steps,
            skipped_few_positives: eplan.skipped_few_positives,
            skipped_few_negatives: eplan.skipped_few_negatives,
            empty_steps: self.state.epoch_empty_steps,
            recall_at_1: score.map(|s| s.recall_at_1),
            recall_at_1_percent: score.map(|s| s.recall_at_1_percent),
            validation_s,
            elapsed_s: self.elapsed_s(),
        }
    }

    /// Writes the weights, the plot and the summary.
    fn finish(&mut self, stopped: Option<String>) -> Result<TrainSummary> {
        self.model.save_weights(&self.paths.weights)?;
        let records = metrics::read_metrics(&self.paths.metrics)?;
        plot_metrics(&records, &self.paths.plot)?;
        let summary = TrainSummary {
            finished: stopped.is_none(),
            stopped,
            epochs_completed: self.state.epoch,
            global_step: self.state.global_step,
            last_loss: self.last_loss,
            last_validation: self.last_validation,
            best_validation: self.state.best,
            elapsed_s: self.elapsed_s(),
            mean_step_s: (self.session_steps > 0)
                .then(|| self.session_step_s / self.session_steps as f64),
        };
        let json = serde_json::to_string_pretty(&summary).map_err(|e| TrainError::Metrics {
            path: self.paths.summary.clone(),
            message: e.to_string(),
        })?;
        write_atomic(&self.paths.summary, json.as_bytes())?;
        Ok(summary)
    }
}

/// Trains `model` on `source` as `config` says, in `options.run_dir` (see the module doc),
/// validating each epoch with `validation` when given.
pub fn train<M: TrainableModel + ?Sized>(
    model: &M,
    source: &dyn TrainingSource,
    mut validation: Option<Validation<'_>>,
    config: &TrainConfig,
    options: &RunOptions,
    observer: &mut dyn TrainObserver,
) -> Result<TrainSummary> {
    config.validate(&options.run_dir.join("config.toml"))?;
    if source.is_empty() {
        return Err(TrainError::Dataset("the training set is empty".into()));
    }
    if source.n_cells() != model.n_cells() {
        return Err(TrainError::Dataset(format!(
            "training clouds have {} cells, the model expects {}",
            source.n_cells(),
            model.n_cells()
        )));
    }
    let paths = RunPaths::new(&options.run_dir);
    std::fs::create_dir_all(&paths.checkpoints)
        .map_err(|e| TrainError::io(&paths.checkpoints, e))?;
    let mut optimizer = Optimizer::new(
        model.trainable_vars(),
        &config.optimizer,
        options.fused_optimizer,
    )?;

    let lr0 = config.schedule.lr_at(config.optimizer.lr, 0);
    let (state, cache) = if options.resume {
        if !paths.latest.exists() {
            return Err(TrainError::Checkpoint {
                path: paths.latest.clone(),
                message: "nothing to resume: no checkpoint".into(),
            });
        }
        if paths.config.exists() {
            let previous = TrainConfig::from_toml_file(&paths.config)?;
            if identity(&previous) != identity(config) {
                return Err(TrainError::Config {
                    path: paths.config.clone(),
                    message: "the run was started with a different config (only epochs, \
                              max_wall_time_s, checkpoint, loader and validation may change \
                              on resume)"
                        .into(),
                });
            }
        }
        let (state, cache) = load_checkpoint(&paths.latest, model, &mut optimizer)?;
        if state.seed != config.seed {
            return Err(TrainError::Checkpoint {
                path: paths.latest.clone(),
                message: format!(
                    "seed {} differs from the config's {}",
                    state.seed, config.seed
                ),
            });
        }
        metrics::truncate_for_resume(&paths.metrics, state.epoch, state.global_step)?;
        (state, cache)
    } else {
        if paths.latest.exists() {
            return Err(TrainError::Checkpoint {
                path: paths.latest.clone(),
                message: "the run directory already holds a checkpoint: resume it or use a new \
                          directory"
                    .into(),
            });
        }
        if paths.metrics.exists() {
            std::fs::remove_file(&paths.metrics).map_err(|e| TrainError::io(&paths.metrics, e))?;
        }
        (TrainState::fresh(config.seed, lr0), None)
    };
    write_atomic(&paths.config, config.to_toml_string()?.as_bytes())?;
    let metrics = MetricsWriter::append(&paths.metrics)?;
    observer.run_start(&state, config);

    let mut run = Run {
        model,
        source,
        config,
        options,
        base_elapsed_s: state.elapsed_s,
        paths,
        optimizer,
        state,
        cache,
        metrics,
        session_start: Instant::now(),
        session_steps: 0,
        session_step_s: 0.0,
        last_loss: None,
        last_validation: None,
        warned_grads: false,
    };

    // The time limit is over all sessions (the elapsed time is in the checkpoint): a resumed
    // run whose budget is spent makes no step; a larger `max_wall_time_s` continues it.
    if let Some(t) = config.max_wall_time_s
        && !run.state.finished
        && run.base_elapsed_s >= t
    {
        let reason = format!(
            "training time limit of {t} s already reached ({:.1} s trained over all sessions); \
             raise max_wall_time_s to continue",
            run.base_elapsed_s
        );
        observer.message(&reason);
        return run.finish(Some(reason));
    }
    while run.state.epoch < config.epochs {
        let epoch = run.state.epoch;
        let lr = config.schedule.lr_at(config.optimizer.lr, epoch);
        run.state.lr = lr;
        let eplan = plan_epoch(source, config, epoch);
        if eplan.steps == 0 {
            return Err(TrainError::Dataset(format!(
                "epoch {epoch}: no step can be made ({} usable queries, {} with too few \
                 positives, {} with too few negatives, {} per step)",
                eplan.order.len(),
                eplan.skipped_few_positives,
                eplan.skipped_few_negatives,
                config.batch.queries_per_step
            )));
        }
        observer.epoch_start(epoch, eplan.steps, run.state.step);
        let mining = config.mining.active(epoch);
        if !mining {
            run.cache = None;
        }
        while run.state.step < eplan.steps {
            let step = run.state.step;
            let mut end = eplan.steps;
            if mining {
                let every = config.mining.refresh_every_steps;
                if step.is_multiple_of(every) || run.cache.is_none() {
                    observer.message(&format!(
                        "epoch {epoch} step {step}: refreshing the latent cache"
                    ));
                    run.cache = Some(describe_all(model, source, config.mining.cache_batch)?);
                }
                end = end.min((step / every + 1) * every);
            }
            if let Some(reason) = run.run_segment(&eplan, end, lr, observer)? {
                // An interrupted session: a partial epoch record with validation when the time
                // budget ran out, so the weights written now are scored.
                if config.max_wall_time_s.is_some() && options.stop_after_steps.is_none() {
                    let best_before = run.state.best;
                    let (score, vs) = run.validate(validation.as_mut())?;
                    let rec = run.epoch_record(&eplan, lr, score, vs);
                    run.metrics.write(&Record::Epoch(rec.clone()))?;
                    observer.epoch_end(&rec);
                    // The checkpoint of this stop was written before the validation: write it
                    // again when the validation is the new best, so a resumed run knows it.
                    if run.state.best != best_before {
                        run.checkpoint(observer)?;
                    }
                }
                observer.message(&reason);
                return run.finish(Some(reason));
            }
        }
        let last = epoch + 1 == config.epochs;
        let every = config.validation.every_epochs;
        let (score, validation_s) = if last || (every > 0 && (epoch + 1).is_multiple_of(every)) {
            run.validate(validation.as_mut())?
        } else {
            (None, 0.0)
        };
        let rec = run.epoch_record(&eplan, lr, score, validation_s);
        run.metrics.write(&Record::Epoch(rec.clone()))?;
        observer.epoch_end(&rec);
        run.state.epoch += 1;
        run.state.step = 0;
        run.state.epoch_loss_sum = 0.0;
        run.state.epoch_loss_count = 0;
        run.state.epoch_empty_steps = 0;
        run.state.finished = run.state.epoch >= config.epochs;
        // Each mining epoch refreshes the cache at its first step: no need to keep it.
        run.cache = None;
        run.checkpoint(observer)?;
        if config.checkpoint.keep_epochs {
            let copy = run
                .paths
                .checkpoints
                .join(format!("epoch-{epoch:03}.safetensors"));
            std::fs::copy(&run.paths.latest, &copy).map_err(|e| TrainError::io(&copy, e))?;
        }
        if !run.state.finished
            && let Some(reason) = run.stop_reason()
        {
            observer.message(&reason);
            return run.finish(Some(reason));
        }
    }
    run.finish(None)
}
