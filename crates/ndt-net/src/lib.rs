//! `ndt-net`: the NDT-Transformer network in candle (T-Net, transformer encoder, NetVLADLoupe),
//! official checkpoint import and a CPU-fast fused attention.
//!
//! ```no_run
//! use ndt_net::{NdtTransformer, NetConfig};
//! let device = candle_core::Device::Cpu;
//! let net = NdtTransformer::from_official("model.pth.tar", NetConfig::paper(), &device)?;
//! use ndt_core::{NdtCell, nalgebra::{Matrix3, Vector3}};
//! let cell = NdtCell { mean: Vector3::zeros(), cov: Matrix3::identity(), n_points: 3 };
//! let cells = vec![cell; 2000]; // one cloud of the paper's 2000 cells
//! let descriptor = net.describe(&ndt_net::CellBatch::one(&cells))?; // [1, 256]
//! # Ok::<(), ndt_net::NetError>(())
//! ```

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

mod alloc;
pub mod attention;
mod cell_batch;
mod config;
pub(crate) mod cpu_eval;
mod describe_many;
mod error;
mod frozen;
mod fused;
mod layers;
mod mha;
mod model;
mod params;
mod pth;
mod pth_check;
pub mod train;
mod train_ops;
mod weights;

pub use alloc::{TensorAllocator, tune_allocator_for_tensors};
pub use cell_batch::CellBatch;
pub use config::{Ablation, InputMode, NetConfig};
pub use cpu_eval::PackedLinear;
pub use describe_many::{
    MAX_NET_CONFIG_FILE_BYTES, describe_many, open_weights, parse_net_config, preset,
    weights_config,
};
pub use error::{MisShaped, NetError};
pub use frozen::{Describe, FrozenNet};
pub use mha::AttentionImpl;
pub use model::{ForwardMode, ForwardOutput, NdtTransformer};
pub use ndt_cpu::Isa;
pub use weights::{CONFIG_METADATA_KEY, read_config};
