//! [`FrozenNet`]: the inference model. It owns a private copy of a network's parameters and
//! their packed eval weights for one instruction-set level, packed once at construction, so no
//! forward pays the packing (about 3.5 ms at paper size) and the packing cannot go stale: nothing
//! outside can change the parameters it was packed from. The `Var`-backed [`NdtTransformer`]
//! stays the model for training; [`FrozenNet`] is what `describe`, `locate`, `loop-closure` and
//! `eval` run.
//!
//! On a non-CPU device no packing exists and the forward is the candle composition.

use std::path::Path;

use candle_core::{Device, Tensor};

use crate::cpu_eval::gemm::Isa;
use crate::cpu_eval::packed::PackedWeights;
use crate::{
    AttentionImpl, CellBatch, ForwardMode, ForwardOutput, NdtTransformer, NetConfig, NetError,
};

/// A network frozen for inference (eval mode, fixed weights).
pub struct FrozenNet {
    net: NdtTransformer,
    packed: Option<PackedWeights>,
}

impl std::fmt::Debug for FrozenNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrozenNet")
            .field("cfg", self.net.config())
            .field("level", &self.level())
            .finish()
    }
}

impl FrozenNet {
    /// Freezes a copy of `net`'s current parameters, packed for the process's level
    /// ([`ndt_cpu::isa`]). Later changes to `net` do not reach the frozen copy.
    pub fn new(net: &NdtTransformer) -> Result<Self, NetError> {
        Self::with_level(net, ndt_cpu::isa())
    }

    /// [`Self::new`] with the kernels of `level` (an error if this CPU does not run it): what
    /// a cross-ISA comparison or timing uses.
    pub fn with_level(net: &NdtTransformer, level: Isa) -> Result<Self, NetError> {
        Self::from_owned(net.deep_copy()?, level)
    }

    /// Freezes a network that nothing else refers to (e.g. one just loaded from a file),
    /// without copying its parameters.
    fn from_owned(mut net: NdtTransformer, level: Isa) -> Result<Self, NetError> {
        if !level.supported() {
            return Err(NetError::InvalidInput(format!(
                "this CPU does not run the {level} kernels (it runs up to {})",
                ndt_cpu::detected()
            )));
        }
        net.set_attention_impl(AttentionImpl::Fused);
        let packed = if net.device().is_cpu() {
            Some(net.packed_weights(level)?)
        } else {
            None
        };
        Ok(Self { net, packed })
    }

    /// Opens any weight file as [`crate::open_weights`] does (own safetensors with its config,
    /// or an official checkpoint with `config`) and freezes it for the process's level.
    pub fn open(
        path: impl AsRef<Path>,
        config: Option<NetConfig>,
        device: &Device,
    ) -> Result<Self, NetError> {
        let net = crate::open_weights(path.as_ref(), config, device)?;
        Self::from_owned(net, ndt_cpu::isa())
    }

    /// The network's configuration.
    pub fn config(&self) -> &NetConfig {
        self.net.config()
    }

    /// The device the forward runs on.
    pub fn device(&self) -> &Device {
        self.net.device()
    }

    /// The level of the packed kernels (`None` off the CPU).
    pub fn level(&self) -> Option<Isa> {
        self.packed.as_ref().map(|p| p.level)
    }

    /// Bytes of packed weights held (0 off the CPU).
    pub fn packed_bytes(&self) -> usize {
        self.packed.as_ref().map_or(0, PackedWeights::packed_bytes)
    }

    /// The frozen parameters as a network (for saving or inspection; a forward through it
    /// packs again).
    pub fn network(&self) -> &NdtTransformer {
        &self.net
    }

    /// Eval forward with its intermediates; `cells`: `[batch, n_cells, 12]` raw.
    pub fn forward_detailed(&self, cells: &Tensor) -> Result<ForwardOutput, NetError> {
        self.net
            .forward_with(cells, ForwardMode::Eval, self.packed.as_ref())
    }

    /// Descriptors `[batch, output_dim]` of `cells`: `[batch, n_cells, 12]` raw.
    pub fn forward(&self, cells: &Tensor) -> Result<Tensor, NetError> {
        Ok(self.forward_detailed(cells)?.descriptor)
    }

    /// Descriptors of a batch of clouds (as [`NdtTransformer::describe`]):
    /// `[cells.clouds(), output_dim]` row-major.
    pub fn describe(&self, cells: &CellBatch) -> Result<Vec<f32>, NetError> {
        self.net.describe_with(cells, self.packed.as_ref())
    }
}

/// What turns raw cells into descriptors: a training-time [`NdtTransformer`] or a
/// [`FrozenNet`]; [`crate::describe_many`] takes either.
pub trait Describe: Sync {
    /// The network's configuration.
    fn config(&self) -> &NetConfig;
    /// Descriptors `[cells.clouds(), output_dim]` (row-major) of a batch of clouds.
    fn describe(&self, cells: &CellBatch) -> Result<Vec<f32>, NetError>;
}

impl Describe for NdtTransformer {
    fn config(&self) -> &NetConfig {
        NdtTransformer::config(self)
    }
    fn describe(&self, cells: &CellBatch) -> Result<Vec<f32>, NetError> {
        NdtTransformer::describe(self, cells)
    }
}

impl Describe for FrozenNet {
    fn config(&self) -> &NetConfig {
        FrozenNet::config(self)
    }
    fn describe(&self, cells: &CellBatch) -> Result<Vec<f32>, NetError> {
        FrozenNet::describe(self, cells)
    }
}
