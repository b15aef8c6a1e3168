//! `ndt-pipeline`: NDT-Transformer place recognition as one library type. A [`Localiser`] owns
//! a sampler config and a network built for each other and goes from a scan to its place:
//! NDT cells ([`Localiser::cells`]), descriptors ([`Localiser::describe_cloud`],
//! [`Localiser::describe_clouds`], [`Localiser::describe_cells`]) and retrieval in a
//! [`DescriptorDb`] ([`Localiser::search`], [`Localiser::locate`]) with typed [`Match`]es.
//! [`benchmark`] runs the Oxford protocol on a prepared benchmark ([`describe_eval_sets`],
//! [`evaluate_prepared`]). [`DefaultModel`] finds the committed default models.
//! One error type, [`PipelineError`].
//!
//! ```
//! use ndt_pipeline::{Localiser, SamplerConfig, load_map, read_cloud};
//! # let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../");
//! # let path = |p: &str| format!("{root}{p}");
//! // The committed small model (1000 cells; trained on normalised benchmark clouds).
//! let localiser =
//!     Localiser::open(path("data/models/small.safetensors"), SamplerConfig::pointnetvlad())?;
//! let map = load_map(path("data/examples/map"))?; // 29 places of one synthetic run
//! let scan = read_cloud(path("data/examples/query.bin"))?; // the same street, another run
//! let descriptor = localiser.describe_cloud(&scan)?; // [256]
//! let matches = localiser.search(&map, &descriptor, 3, None)?;
//! let best = &matches[0].place; // 0.34 m from where the query was taken
//! assert_eq!(best.file, "2014-12-09-11-48-56/pointcloud_20m/1418125761278247.bin");
//! # Ok::<(), ndt_pipeline::PipelineError>(())
//! ```
//!
//! The crates below are re-exported ([`core`], [`sample`], [`net`], [`index`], [`eval`],
//! [`data`]), so this crate is the only one a user needs to import.

pub mod benchmark;
mod error;
mod files;
mod localiser;
mod models;

pub use benchmark::{EvalOptions, Evaluation, describe_eval_sets, evaluate_prepared};
pub use error::{PipelineError, Result};
pub use files::{load_map, read_cloud, read_cloud_with};
pub use localiser::{DEFAULT_BATCH, Localiser, Match, Prior};
pub use models::{DefaultModel, MODELS_DIR_ENV};
pub use ndt_data::cloud_io::{CloudHygiene, CropBox, HygieneReport, NonFinite};

pub use ndt_core as core;
pub use ndt_data as data;
pub use ndt_eval as eval;
pub use ndt_index as index;
pub use ndt_net as net;
pub use ndt_sample as sample;

pub use ndt_core::{Cloud, NdtCell};
pub use ndt_index::{DescriptorDb, Descriptors, PlaceMeta, Position, Timestamp};
pub use ndt_net::{CellBatch, FrozenNet, NetConfig};
pub use ndt_sample::SamplerConfig;
