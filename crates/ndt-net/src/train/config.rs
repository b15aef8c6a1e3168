//! `TrainConfig`: every setting of a training run, read from TOML, defaults = the paper's
//! (`method.md` section 4 and the official `config.py`).
//!
//! A config file only needs the keys it changes: every section and field has a default.
//!
//! ```toml
//! epochs = 20
//! [optimizer]
//! kind = "adam"
//! lr = 1e-5
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::{Result, TrainError};
use super::smooth_ap::SmoothApConfig;

/// Everything that defines a training run. Defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of every random choice (batches, mining samples, augmentation, dropout). Default 42.
    pub seed: u64,
    /// Number of epochs (one epoch = every usable query once). Paper: 20.
    pub epochs: usize,
    /// Stop an epoch after this many steps (quick runs, tests). Default: none (the full epoch).
    pub max_steps_per_epoch: Option<usize>,
    /// Stop the run (after a checkpoint) once this much training wall time has passed, seconds,
    /// counted over all sessions of the run (the checkpoint stores the time trained so far). A
    /// `--resume` with a larger value continues it; with the same value it stops before any
    /// step. Default: none.
    pub max_wall_time_s: Option<f64>,
    /// Batch composition.
    pub batch: BatchConfig,
    /// The metric-learning loss.
    pub loss: LossConfig,
    /// The optimiser.
    pub optimizer: OptimizerConfig,
    /// The learning-rate schedule.
    pub schedule: ScheduleConfig,
    /// Hard negative mining.
    pub mining: MiningConfig,
    /// Data augmentation (off by default).
    pub augment: AugmentConfig,
    /// Checkpointing.
    pub checkpoint: CheckpointConfig,
    /// Data loading.
    pub loader: LoaderConfig,
    /// Validation on the evaluation sets.
    pub validation: ValidationConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 42,
            epochs: 20,
            max_steps_per_epoch: None,
            max_wall_time_s: None,
            batch: BatchConfig::default(),
            loss: LossConfig::default(),
            optimizer: OptimizerConfig::default(),
            schedule: ScheduleConfig::default(),
            mining: MiningConfig::default(),
            augment: AugmentConfig::default(),
            checkpoint: CheckpointConfig::default(),
            loader: LoaderConfig::default(),
            validation: ValidationConfig::default(),
        }
    }
}

/// How a step's clouds are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchSampler {
    /// Query tuples (query, positives, negatives, other negative): the paper's batches.
    #[default]
    Tuples,
    /// Pairs of one place (MinkLoc3D / MinkLoc3Dv2's `BatchSampler`): every usable cloud of the
    /// epoch, shuffled, takes one of its positives not yet used this epoch (or any positive
    /// when all are used) as its partner; a step is `queries_per_step` consecutive pairs, so
    /// `2 * queries_per_step` clouds whose relations an in-batch loss uses (MinkLoc3Dv2's
    /// `batch_size = 2048` is `queries_per_step = 1024`). The last incomplete step of an epoch
    /// is dropped.
    PlacePairs,
}

/// How a step's batch is made (`method.md` section 4: 2 x (1 + 2 + 18 + 1) = 44 clouds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchConfig {
    /// Query tuples (paper, default) or pairs of one place (MinkLoc3Dv2).
    pub sampler: BatchSampler,
    /// Queries per step (pairs per step with the `place_pairs` sampler). Paper: 2.
    pub queries_per_step: usize,
    /// Positives per query (sampled from those within 10 m). Paper: 2. Queries with fewer are
    /// skipped and counted.
    pub positives_per_query: usize,
    /// Negatives per query (beyond 50 m). Paper: 18. Queries with fewer are skipped and counted.
    pub negatives_per_query: usize,
    /// Add the "other negative" (no positive of the query nor of any chosen negative) that the
    /// quadruplet loss needs. Paper: true.
    pub other_negative: bool,
    /// Multi-staged backpropagation (MinkLoc3Dv2's `batch_split_size`): embed the step's clouds
    /// in chunks of this many with the graph of one chunk at a time, so memory is bounded by
    /// the chunk, not the batch ([`super::multi_staged_backward`]). In-batch losses only. With
    /// a chunk smaller than the batch, BatchNorm uses each chunk's statistics (as MinkLoc3Dv2).
    /// Default: none (one pass).
    pub split_size: Option<usize>,
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            queries_per_step: 2,
            positives_per_query: 2,
            negatives_per_query: 18,
            other_negative: true,
            sampler: BatchSampler::Tuples,
            split_size: None,
        }
    }
}

impl BatchConfig {
    /// Clouds per query tuple: `1 + positives + negatives (+ 1)` (2 with the `place_pairs`
    /// sampler).
    pub fn tuple_len(&self) -> usize {
        match self.sampler {
            BatchSampler::Tuples => {
                1 + self.positives_per_query
                    + self.negatives_per_query
                    + usize::from(self.other_negative)
            }
            BatchSampler::PlacePairs => 2,
        }
    }

    /// Clouds per step.
    pub fn clouds_per_step(&self) -> usize {
        self.queries_per_step * self.tuple_len()
    }
}

/// Which loss to train with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Lazy quadruplet loss (paper eq. 8). Needs `batch.other_negative`.
    Quadruplet,
    /// Lazy triplet loss (the first term of the quadruplet loss).
    Triplet,
    /// Batch-hard triplet loss over every cloud of the step (beyond the paper; the in-batch
    /// mining of MinkLoc3D): each cloud with a positive and a negative in the batch is an
    /// anchor, with its farthest (or nearest, see `positive`) positive and its nearest negative,
    /// `[margin_1 + pos - neg]_+` on squared distances. Positives and negatives are the
    /// dataset's 10 m / 50 m relations between the batch's clouds, so a step of `Q` queries with
    /// one positive each and no sampled negatives gives `2Q` anchors with `2Q - 2` candidate
    /// negatives each.
    BatchHard,
    /// Truncated Smooth-AP over every pair of the step (MinkLoc3Dv2; settings in
    /// `loss.smooth_ap`, [`super::truncated_smooth_ap`]): positives and negatives are the
    /// dataset's 10 m / 50 m relations between the batch's clouds. Usually with the
    /// `place_pairs` sampler, large batches and `batch.split_size`.
    SmoothAp,
}

impl LossKind {
    /// Whether the loss relates every cloud of the step to every other (needs the step's
    /// [`super::PairRelations`]) rather than working on query tuples.
    pub fn in_batch(self) -> bool {
        matches!(self, LossKind::BatchHard | LossKind::SmoothAp)
    }
}

/// Which positive distance the loss uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositiveChoice {
    /// The farthest positive (official NDT-Transformer code, default).
    Hardest,
    /// The nearest positive (PointNetVLAD's `TRIPLET_USE_BEST_POSITIVES`).
    Nearest,
}

/// The loss and its margins (on squared Euclidean distances).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// Quadruplet (paper) or triplet.
    pub kind: LossKind,
    /// Margin alpha of the query-negative term. Paper: 0.5.
    pub margin_1: f64,
    /// Margin beta of the other-negative term. Paper: 0.2.
    pub margin_2: f64,
    /// Hardest (official) or nearest positive.
    pub positive: PositiveChoice,
    /// Lazy (max over negatives, paper) or summed over negatives.
    pub lazy: bool,
    /// Average only over tuples with a non-zero loss (official `LOSS_IGNORE_ZERO_BATCH`, false).
    pub ignore_zero_loss: bool,
    /// The truncated Smooth-AP settings (`kind = "smooth_ap"`; MinkLoc3Dv2's defaults).
    pub smooth_ap: SmoothApConfig,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            kind: LossKind::Quadruplet,
            margin_1: 0.5,
            margin_2: 0.2,
            positive: PositiveChoice::Hardest,
            lazy: true,
            ignore_zero_loss: false,
            smooth_ap: SmoothApConfig::default(),
        }
    }
}

/// Which optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// Adam as torch defines it (official code).
    Adam,
    /// SGD with momentum (the paper's text: momentum 0.9).
    Sgd,
}

/// Optimiser hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimizerConfig {
    /// Adam (official) or SGD.
    pub kind: OptimizerKind,
    /// Base learning rate. Paper: 1e-5.
    pub lr: f64,
    /// Adam beta1. torch: 0.9.
    pub beta1: f64,
    /// Adam beta2. torch: 0.999.
    pub beta2: f64,
    /// Adam epsilon. torch: 1e-8.
    pub eps: f64,
    /// SGD momentum. Paper: 0.9.
    pub momentum: f64,
    /// L2 weight decay added to the gradient (torch convention, not decoupled). Official: 0.
    pub weight_decay: f64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            kind: OptimizerKind::Adam,
            lr: 1e-5,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            momentum: 0.9,
            weight_decay: 0.0,
        }
    }
}

/// Step decay of the learning rate (torch `MultiStepLR`, stepped once per epoch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// 0-based epochs from which the rate is multiplied by `gamma` once more. Paper: [9, 15].
    pub milestones: Vec<usize>,
    /// Decay factor. Paper: 0.1.
    pub gamma: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            milestones: vec![9, 15],
            gamma: 0.1,
        }
    }
}

impl ScheduleConfig {
    /// The learning rate of 0-based `epoch` for base rate `lr`.
    pub fn lr_at(&self, lr: f64, epoch: usize) -> f64 {
        let n = self.milestones.iter().filter(|&&m| epoch >= m).count();
        lr * self.gamma.powi(n as i32)
    }
}

/// Hard negative mining (PointNetVLAD practice).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MiningConfig {
    /// First 0-based epoch that uses hard negatives; none = never (`start_epoch = "never"` in
    /// TOML). PointNetVLAD: epoch > 5, i.e. 6.
    #[serde(with = "epoch_or_never")]
    pub start_epoch: Option<usize>,
    /// Refresh the latent cache (eval-mode descriptors of every training cloud) every this many
    /// steps of an epoch (and at the first step of each mining epoch). PointNetVLAD: 700.
    pub refresh_every_steps: usize,
    /// Size of the random sample of the query's negatives searched for hard ones.
    /// PointNetVLAD: 4000.
    pub sample_negatives: usize,
    /// Hard negatives per query (nearest in descriptor space); the rest are random.
    /// PointNetVLAD: 10.
    pub hard_negatives: usize,
    /// Clouds per forward pass while refreshing the cache.
    pub cache_batch: usize,
}

impl Default for MiningConfig {
    fn default() -> Self {
        Self {
            start_epoch: Some(6),
            refresh_every_steps: 700,
            sample_negatives: 4000,
            hard_negatives: 10,
            cache_batch: 8,
        }
    }
}

impl MiningConfig {
    /// Whether 0-based `epoch` uses hard negatives.
    pub fn active(&self, epoch: usize) -> bool {
        self.start_epoch.is_some_and(|s| epoch >= s)
    }
}

/// Augmentation of every cloud of a batch (off by default: the paper does not augment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Master switch. Default false.
    pub enabled: bool,
    /// Rotation about the vertical (z) axis, uniform in [-max, max] degrees; rotates cell means
    /// and covariances (C' = R C R^T). Default 180 (any heading); 0 = off.
    pub max_rotation_deg: f64,
    /// Standard deviation of the Gaussian jitter added to cell means, in the units of the
    /// prepared cells (PointNetVLAD: 0.01 in its normalised frame); 0 = off.
    pub jitter_sigma: f64,
    /// The jitter is clipped to [-clip, clip] (PointNetVLAD: 0.05).
    pub jitter_clip: f64,
    /// Probability of mirroring the cloud across the x-z plane (`y -> -y`), and independently
    /// across the y-z plane (`x -> -x`); means and covariances (`C' = F C F`). MinkLoc3Dv2's
    /// `RandomFlip` uses 0.25 per axis. Default 0 (off).
    pub flip_probability: f64,
    /// Drop a uniformly random fraction in `[0, max]` of the cells, each replaced by a copy of a
    /// random kept cell (the network takes a fixed cell count; a repeated cell changes nothing
    /// a max-pool sees, as a missing one would). Default 0 (off).
    pub drop_max_fraction: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            max_rotation_deg: 180.0,
            jitter_sigma: 0.01,
            jitter_clip: 0.05,
            flip_probability: 0.0,
            drop_max_fraction: 0.0,
        }
    }
}

/// Checkpointing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Also write a checkpoint every this many steps (besides every epoch end); 0 = only epochs.
    /// Default 200.
    pub every_steps: usize,
    /// Keep a copy of each epoch's checkpoint (`epoch-NNN.safetensors`) besides `latest`.
    /// Default false (a paper-size checkpoint with Adam moments is ~250 MB).
    pub keep_epochs: bool,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            every_steps: 200,
            keep_epochs: false,
        }
    }
}

/// Background loading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoaderConfig {
    /// Batches loaded ahead by the background thread. Default 2.
    pub prefetch: usize,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self { prefetch: 2 }
    }
}

/// Validation each epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidationConfig {
    /// Validate every this many epochs (and after the last); 0 = only after the last.
    /// Default 1.
    pub every_epochs: usize,
    /// Clouds per eval-mode forward pass. Default 8.
    pub batch: usize,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            every_epochs: 1,
            batch: 8,
        }
    }
}

impl TrainConfig {
    /// Parses a TOML document; `path` only names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let config: Self = toml::from_str(text).map_err(|e| TrainError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate(path)?;
        Ok(config)
    }

    /// Reads and validates a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml_str(&text, path)
    }

    /// The config as TOML (every field written, so a run directory documents the whole run).
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| TrainError::Config {
            path: Default::default(),
            message: e.to_string(),
        })
    }

    /// Checks the settings that would make training meaningless.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |message: String| {
            Err(TrainError::Config {
                path: path.to_path_buf(),
                message,
            })
        };
        let b = &self.batch;
        if b.sampler == BatchSampler::PlacePairs {
            if !self.loss.kind.in_batch() {
                return bad(format!(
                    "batch.sampler = \"place_pairs\" needs an in-batch loss (loss.kind = \
                     \"smooth_ap\" or \"batch_hard\"), not {:?}",
                    self.loss.kind
                ));
            }
            if self.mining.start_epoch.is_some() {
                return bad(
                    "batch.sampler = \"place_pairs\" draws no negatives to mine: set \
                     mining.start_epoch = \"never\""
                        .into(),
                );
            }
        }
        if let Some(split) = b.split_size {
            if split == 0 {
                return bad("batch.split_size must be >= 1 (or absent for one pass)".into());
            }
            if !self.loss.kind.in_batch() {
                return bad(
                    "batch.split_size (multi-staged backpropagation) needs an in-batch \
                     loss (loss.kind = \"smooth_ap\" or \"batch_hard\")"
                        .into(),
                );
            }
        }
        if self.loss.kind == LossKind::SmoothAp {
            let sap = &self.loss.smooth_ap;
            if !(sap.tau > 0.0 && sap.tau.is_finite()) || sap.positives_per_query == 0 {
                return bad(format!(
                    "loss.smooth_ap needs tau > 0 and positives_per_query >= 1 (got {} and {})",
                    sap.tau, sap.positives_per_query
                ));
            }
            if !sap.margin.is_finite() {
                return bad(format!(
                    "loss.smooth_ap.margin must be finite, got {}",
                    sap.margin
                ));
            }
        }
        if self.loss.kind.in_batch() {
            if b.queries_per_step < 2 || b.positives_per_query == 0 {
                return bad("batch: an in-batch loss needs queries_per_step >= 2 and \
                     positives_per_query >= 1"
                    .into());
            }
        } else if b.queries_per_step == 0
            || b.positives_per_query == 0
            || b.negatives_per_query == 0
        {
            return bad("batch: queries, positives and negatives per step must be >= 1".into());
        }
        if self.loss.kind == LossKind::Quadruplet && !b.other_negative {
            return bad("loss.kind = \"quadruplet\" needs batch.other_negative = true".into());
        }
        if !(self.optimizer.lr > 0.0 && self.optimizer.lr.is_finite()) {
            return bad(format!(
                "optimizer.lr must be > 0, got {}",
                self.optimizer.lr
            ));
        }
        if self.mining.start_epoch.is_some() {
            if self.mining.refresh_every_steps == 0 || self.mining.cache_batch == 0 {
                return bad("mining.refresh_every_steps and cache_batch must be >= 1".into());
            }
            if self.mining.hard_negatives > b.negatives_per_query {
                return bad(format!(
                    "mining.hard_negatives ({}) > batch.negatives_per_query ({})",
                    self.mining.hard_negatives, b.negatives_per_query
                ));
            }
        }
        let a = &self.augment;
        if !(0.0..=1.0).contains(&a.flip_probability) || !(0.0..1.0).contains(&a.drop_max_fraction)
        {
            return bad(format!(
                "augment.flip_probability must be in [0, 1] and augment.drop_max_fraction in \
                 [0, 1) (got {} and {})",
                a.flip_probability, a.drop_max_fraction
            ));
        }
        if self.validation.batch == 0 {
            return bad("validation.batch must be >= 1".into());
        }
        Ok(())
    }
}

/// `Option<usize>` as an integer or the string `"never"` (TOML has no null): `None` is written
/// as `"never"`.
mod epoch_or_never {
    use serde::{Deserialize, Deserializer, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Epoch(usize),
        Word(String),
    }

    pub(super) fn serialize<S: Serializer>(v: &Option<usize>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(e) => s.serialize_u64(*e as u64),
            None => s.serialize_str("never"),
        }
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<usize>, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Epoch(e) => Ok(Some(e)),
            Repr::Word(w) if w == "never" => Ok(None),
            Repr::Word(w) => Err(serde::de::Error::custom(format!(
                "expected an epoch number or \"never\", got \"{w}\""
            ))),
        }
    }
}
