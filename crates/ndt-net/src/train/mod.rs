//! Training of the NDT-Transformer (`method.md` section 4): batches of query tuples, the lazy
//! quadruplet / triplet losses, hard negative mining, Adam / SGD with a step schedule,
//! augmentation, atomic checkpoints with exact resume, metrics, validation and a plot.
//!
//! `ndt-net` knows no dataset format: a training set is anything implementing
//! [`TrainingSource`], validation is a [`Validation`] (clouds plus a score function), and the
//! network is anything implementing [`TrainableModel`] (done for [`crate::NdtTransformer`]).
//! `cargo xtask train` wires `ndt-data` and `ndt-eval` into these.
//!
//! Determinism: every random choice is drawn from a ChaCha8 stream keyed by
//! `(seed, purpose, epoch, step, slot)` ([`rng`]), the dropout key is the global step, and
//! checkpoints hold the model, the optimiser moments, the latent cache and the position; so an
//! interrupted run resumed from its checkpoint ends with bit-identical weights.
//!
//! ```no_run
//! use ndt_net::train::{InMemorySource, NoObserver, RunOptions, TrainConfig, train};
//! use ndt_net::{NdtTransformer, NetConfig};
//! # fn main() -> Result<(), ndt_net::train::TrainError> {
//! let net = NdtTransformer::new(NetConfig::small(), &candle_core::Device::Cpu)?;
//! let source = InMemorySource::default(); // or a prepared dataset
//! let config = TrainConfig::default(); // the paper's settings
//! let summary = train(&net, &source, None, &config, &RunOptions::new("runs/a"), &mut NoObserver)?;
//! println!("{} steps, last loss {:?}", summary.global_step, summary.last_loss);
//! # Ok(()) }
//! ```

mod augment;
mod batch;
mod checkpoint;
mod config;
mod error;
mod loss;
mod metrics;
mod mining;
mod model;
mod multi_stage;
mod optim;
mod plot;
pub mod rng;
mod smooth_ap;
mod source;
mod step;
mod trainer;

pub use augment::{augment_cells, drop_cells, flip_cells, jitter_means, rotate_cells_z};
pub use batch::{EpochPlan, PairRelations, QueryTuple, StepPlan, plan_epoch, plan_step};
pub use checkpoint::{
    BestValidation, STATE_FORMAT, STATE_METADATA_KEY, TrainState, load_checkpoint, read_state,
    save_checkpoint, write_atomic,
};
pub use config::{
    AugmentConfig, BatchConfig, BatchSampler, CheckpointConfig, LoaderConfig, LossConfig, LossKind,
    MiningConfig, OptimizerConfig, OptimizerKind, PositiveChoice, ScheduleConfig, TrainConfig,
    ValidationConfig,
};
pub use error::{Result, TrainError};
pub use loss::{
    TupleDescriptors, batch_hard_loss, batch_loss, quadruplet_loss, step_loss, triplet_loss,
};
pub use metrics::{
    EpochRecord, MetricsWriter, Record, StepRecord, read_metrics, truncate_for_resume,
};
pub use mining::{Descriptors, LatentCache};
pub use model::{TrainableModel, describe_all, load_batch};
pub use multi_stage::multi_staged_backward;
pub use optim::{Optimizer, OptimizerState, StepReport};
pub use plot::{FONT_CANDIDATES, plot_metrics};
pub use smooth_ap::{PairMasks, Similarity, SmoothApConfig, truncated_smooth_ap};
pub use source::{CloudSource, ConcatTraining, InMemorySource, TrainingSource};
pub use step::{MAX_CHUNKS_PER_STEP, chunk_key, step_gradients};
pub use trainer::{
    NoObserver, RunOptions, RunPaths, ScoreFn, TrainObserver, TrainSummary, Validation,
    ValidationScore, train,
};
