//! [`NdtTransformer`]: the network (T-Net, conv1+BN, post-norm encoder, skip concat, conv2+BN,
//! NetVLADLoupe with context gating), its parameters and its forward passes.
//!
//! Internally every per-cell stage works on channel-last rows `[batch * n_cells, channels]`, so
//! each 1x1 convolution / linear layer is one large matmul over the whole batch.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;

use crate::cpu_eval::encoder::EncoderWeights;
use crate::cpu_eval::gemm::Isa;
use crate::cpu_eval::packed::{PackedBn, PackedWeights, TNetPacked, VladPacked};
use crate::fused::{Init, gemm_fused, pack_in_out, pack_out_in, packed_linear, with_cpu_slice};
use crate::layers::{self, BatchNorm, Mode, param};
use crate::mha::AttentionImpl;
use crate::params::{ENCODER, Kind, ParamSpec, TNET, init_tensors, param_specs};
use crate::train_ops;
use crate::{CellBatch, InputMode, NetConfig, NetError};

/// How to run a forward pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ForwardMode {
    /// Inference: BatchNorm running statistics, no dropout, no autograd graph.
    Eval,
    /// Training: BatchNorm batch statistics (running statistics are updated), dropout with this
    /// probability (normally [`NetConfig::dropout`]), differentiable graph kept.
    Train {
        /// Dropout probability used in the transformer layers.
        dropout: f32,
    },
}

/// Every intermediate a golden test or a caller may want from one forward pass.
#[derive(Debug, Clone)]
pub struct ForwardOutput {
    /// T-Net transform `[batch, 3, 3]` (means are transformed as rows: mu' = mu . T); `None`
    /// without T-Net.
    pub tnet_transform: Option<Tensor>,
    /// What conv1 sees `[batch, n_cells, channels]`: transformed means and/or scaled (and, with
    /// `covariance_transform`, transformed) covariances, per [`crate::InputMode`].
    pub network_input: Tensor,
    /// Transformer encoder output `[batch, n_cells, d_model]`.
    pub encoder: Tensor,
    /// Per-cell features after skip concat, conv2, BN and ReLU `[batch, n_cells, emb_dims]`
    /// (the official "transformer features", channel-last).
    pub features: Tensor,
    /// Descriptors `[batch, output_dim]` (not L2-normalised, as in the official code).
    pub descriptor: Tensor,
}

struct TNetParams {
    conv: [(Var, Var); 3],
    fc: [(Var, Var); 3],
}

struct EncoderLayer {
    in_w: Var,
    in_b: Var,
    out_w: Var,
    out_b: Var,
    lin1: (Var, Var),
    lin2: (Var, Var),
    norm1: (Var, Var),
    norm2: (Var, Var),
}

struct NetVlad {
    cluster_w: Var,
    cluster_w2: Var,
    hidden1_w: Var,
    bn1: BatchNorm,
    bn2: BatchNorm,
    gating_w: Var,
    gating_bn: BatchNorm,
}

/// The NDT-Transformer network.
///
/// Parameters live in a [`VarMap`] under their official `state_dict` names and shapes (see
/// [`NdtTransformer::params`]); BatchNorm running statistics in a second one
/// ([`NdtTransformer::buffers`]) so an optimizer over `params().all_vars()` never touches them.
pub struct NdtTransformer {
    cfg: NetConfig,
    device: Device,
    params: VarMap,
    buffers: VarMap,
    specs: Vec<ParamSpec>,
    vars: BTreeMap<String, Var>,
    tnet: Option<TNetParams>,
    conv1: Var,
    bn1: BatchNorm,
    layers: Vec<EncoderLayer>,
    conv2: Var,
    bn2: BatchNorm,
    vlad: NetVlad,
    /// Attention kernel of the encoder layers.
    attention: AttentionImpl,
    /// Train-mode forwards so far: keys the dropout masks (seeded from `cfg.seed`).
    train_steps: AtomicU64,
    /// PyTorch's `<bn>.num_batches_tracked` of every BatchNorm, by full official name: train-mode
    /// forwards that updated its running statistics (informational with momentum 0.1; kept so a
    /// file round-trips to PyTorch's `load_state_dict(strict=True)`).
    batches_tracked: BTreeMap<String, AtomicI64>,
}

/// Suffix of PyTorch's BatchNorm counter.
pub(crate) const BATCHES_TRACKED: &str = "num_batches_tracked";

impl std::fmt::Debug for NdtTransformer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NdtTransformer")
            .field("cfg", &self.cfg)
            .field("device", &self.device)
            .field("tensors", &self.vars.len())
            .finish()
    }
}

impl NdtTransformer {
    /// A freshly initialised network (PyTorch-like init, seeded from `cfg.seed`; T-Net fc3 zero
    /// so the initial transform is the identity).
    pub fn new(cfg: NetConfig, device: &Device) -> Result<Self, NetError> {
        cfg.validate()?;
        let specs = param_specs(&cfg);
        let tensors = init_tensors(&specs, cfg.seed, device)?;
        Self::from_tensors(cfg, device, specs, tensors)
    }

    /// A network of `cfg` whose tensors are all zero: the target of a weight import, which
    /// overwrites every tensor or fails ([`Self::import_weights`]), so loading a file skips the
    /// random initialisation of [`Self::new`] (about 0.35 s of CPU at paper size). Never handed
    /// to a caller before a successful import.
    pub(crate) fn zeroed_for_import(cfg: NetConfig, device: &Device) -> Result<Self, NetError> {
        cfg.validate()?;
        let specs = param_specs(&cfg);
        let tensors = specs
            .iter()
            .map(|spec| Tensor::zeros(spec.shape.as_slice(), DType::F32, device))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Self::from_tensors(cfg, device, specs, tensors)
    }

    /// The network with the given tensors, one per spec in order (shapes already checked).
    fn from_tensors(
        cfg: NetConfig,
        device: &Device,
        specs: Vec<ParamSpec>,
        tensors: Vec<Tensor>,
    ) -> Result<Self, NetError> {
        let params = VarMap::new();
        let buffers = VarMap::new();
        let mut vars = BTreeMap::new();
        for (spec, t) in specs.iter().zip(tensors) {
            let var = Var::from_tensor(&t)?;
            let map = match spec.kind {
                Kind::Trainable => &params,
                Kind::Buffer => &buffers,
            };
            map.data()
                .lock()
                .map_err(|_| NetError::InvalidConfig("poisoned VarMap lock".into()))?
                .insert(spec.name.clone(), var.clone());
            vars.insert(spec.name.clone(), var);
        }
        let self_specs = specs.clone();
        let get = |name: &str| -> Var { vars[name].clone() };
        let pair = |p: &str| (get(&format!("{p}.weight")), get(&format!("{p}.bias")));
        let bn = |p: &str| BatchNorm {
            weight: get(&format!("{p}.weight")),
            bias: get(&format!("{p}.bias")),
            running_mean: get(&format!("{p}.running_mean")),
            running_var: get(&format!("{p}.running_var")),
        };
        let tnet = cfg.tnet.then(|| TNetParams {
            conv: [
                pair(&format!("{TNET}.conv1")),
                pair(&format!("{TNET}.conv2")),
                pair(&format!("{TNET}.conv3")),
            ],
            fc: [
                pair(&format!("{TNET}.fc1")),
                pair(&format!("{TNET}.fc2")),
                pair(&format!("{TNET}.fc3")),
            ],
        });
        let layers = (0..cfg.layers)
            .map(|i| {
                let p = format!("{ENCODER}.{i}");
                EncoderLayer {
                    in_w: get(&format!("{p}.self_attn.in_proj_weight")),
                    in_b: get(&format!("{p}.self_attn.in_proj_bias")),
                    out_w: get(&format!("{p}.self_attn.out_proj.weight")),
                    out_b: get(&format!("{p}.self_attn.out_proj.bias")),
                    lin1: pair(&format!("{p}.linear1")),
                    lin2: pair(&format!("{p}.linear2")),
                    norm1: pair(&format!("{p}.norm1")),
                    norm2: pair(&format!("{p}.norm2")),
                }
            })
            .collect();
        let vlad = NetVlad {
            cluster_w: get("net_vlad.cluster_weights"),
            cluster_w2: get("net_vlad.cluster_weights2"),
            hidden1_w: get("net_vlad.hidden1_weights"),
            bn1: bn("net_vlad.bn1"),
            bn2: bn("net_vlad.bn2"),
            gating_w: get("net_vlad.context_gating.gating_weights"),
            gating_bn: bn("net_vlad.context_gating.bn1"),
        };
        Ok(Self {
            conv1: get("Transformer.conv1.weight"),
            bn1: bn("Transformer.bn1"),
            conv2: get("Transformer.conv2.weight"),
            bn2: bn("Transformer.bn2"),
            tnet,
            layers,
            vlad,
            cfg,
            device: device.clone(),
            params,
            buffers,
            specs,
            vars,
            attention: AttentionImpl::default(),
            train_steps: AtomicU64::new(0),
            batches_tracked: batch_norm_prefixes(&self_specs)
                .map(|p| (format!("{p}.{BATCHES_TRACKED}"), AtomicI64::new(0)))
                .collect(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NetConfig {
        &self.cfg
    }

    /// The device the tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Trainable parameters by official name (give `params().all_vars()` to an optimizer).
    pub fn params(&self) -> &VarMap {
        &self.params
    }

    /// BatchNorm running statistics by official name (updated by train-mode forwards).
    pub fn buffers(&self) -> &VarMap {
        &self.buffers
    }

    /// Every tensor (parameters and buffers) by official name, sorted by name.
    pub fn named_tensors(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    /// Trainable parameters by official name, sorted by name.
    pub fn trainable(&self) -> Vec<(&str, &Var)> {
        self.specs
            .iter()
            .filter(|s| s.kind == Kind::Trainable)
            .map(|s| (s.name.as_str(), &self.vars[&s.name]))
            .collect::<BTreeMap<_, _>>()
            .into_iter()
            .collect()
    }

    /// Number of trainable scalars.
    pub fn num_trainable(&self) -> usize {
        self.trainable().iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// PyTorch's `num_batches_tracked` of every BatchNorm, by official name (e.g.
    /// `Transformer.bn1.num_batches_tracked`): the train-mode forwards since creation, or the
    /// value of the imported file (0 for files written before the counters were saved).
    pub fn num_batches_tracked(&self) -> BTreeMap<String, i64> {
        self.batches_tracked
            .iter()
            .map(|(k, v)| (k.clone(), v.load(Ordering::Relaxed)))
            .collect()
    }

    /// Sets the `num_batches_tracked` counters (names as [`Self::num_batches_tracked`]), e.g.
    /// from a training checkpoint. Every name must be one of this model's; checked before any
    /// counter changes. Counters not named keep their value.
    pub fn set_num_batches_tracked(
        &self,
        counters: &BTreeMap<String, i64>,
    ) -> Result<(), NetError> {
        if let Some(unknown) = counters
            .keys()
            .find(|k| !self.batches_tracked.contains_key(*k))
        {
            return Err(NetError::InvalidConfig(format!(
                "no BatchNorm counter {unknown:?} in this model"
            )));
        }
        for (name, n) in counters {
            self.batches_tracked[name].store(*n, Ordering::Relaxed);
        }
        Ok(())
    }

    /// Every tensor in PyTorch's `state_dict()` order and form (what the official model's
    /// `load_state_dict(strict=True)` expects): parameters and running statistics as f32 CPU
    /// tensors, each BatchNorm's `num_batches_tracked` as an i64 scalar after its running
    /// variance.
    pub fn state_dict(&self) -> Result<Vec<(String, Tensor)>, NetError> {
        let mut out = Vec::with_capacity(self.specs.len() + self.batches_tracked.len());
        for spec in &self.specs {
            let t = self.vars[&spec.name]
                .as_detached_tensor()
                .to_device(&Device::Cpu)?;
            out.push((spec.name.clone(), t));
            if let Some(prefix) = spec.name.strip_suffix(".running_var") {
                let name = format!("{prefix}.{BATCHES_TRACKED}");
                if let Some(n) = self.batches_tracked.get(&name) {
                    let t = Tensor::new(n.load(Ordering::Relaxed), &Device::Cpu)?;
                    out.push((name, t));
                }
            }
        }
        Ok(out)
    }

    /// Expected name -> shape of every tensor of a weight file for this config.
    pub fn expected_shapes(&self) -> BTreeMap<String, Vec<usize>> {
        self.specs
            .iter()
            .map(|s| (s.name.clone(), s.shape.clone()))
            .collect()
    }

    /// Chooses the attention kernel (default [`AttentionImpl::Fused`]).
    pub fn set_attention_impl(&mut self, kernel: AttentionImpl) {
        self.attention = kernel;
    }

    /// The attention kernel in use.
    pub fn attention_impl(&self) -> AttentionImpl {
        self.attention
    }

    /// Sets the number of train-mode forwards done so far (the dropout-mask key), e.g. when
    /// resuming training.
    pub fn set_train_steps(&self, steps: u64) {
        self.train_steps.store(steps, Ordering::Relaxed);
    }

    /// Descriptors of a batch of clouds, without any candle type at the boundary.
    ///
    /// `cells`: clouds of this network's `n_cells` cells (the rows `[mu (3) | C row-major (9)]`
    /// with the covariance unscaled: the model applies `cov_scale`). Returns
    /// `[cells.clouds(), output_dim]` row-major. Eval mode.
    pub fn describe(&self, cells: &CellBatch) -> Result<Vec<f32>, NetError> {
        self.describe_with(cells, None)
    }

    /// [`Self::describe`] with the packed eval weights `frozen` (see [`Self::forward_with`]).
    pub(crate) fn describe_with(
        &self,
        cells: &CellBatch,
        frozen: Option<&PackedWeights>,
    ) -> Result<Vec<f32>, NetError> {
        if cells.n_cells() != self.cfg.n_cells {
            return Err(NetError::CellCount {
                cloud: 0,
                found: cells.n_cells(),
                expected: self.cfg.n_cells,
            });
        }
        let batch = cells.clouds();
        check_cells(cells.rows(), batch, self.cfg.n_cells)?;
        let x = Tensor::from_slice(cells.rows(), (batch, self.cfg.n_cells, 12), &self.device)?;
        let y = self.forward_with(&x, ForwardMode::Eval, frozen)?.descriptor;
        Ok(y.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Descriptors `[batch, output_dim]` of raw cells `[batch, n_cells, 12]` (f32). `train`
    /// selects [`ForwardMode::Train`] with the configured dropout, else [`ForwardMode::Eval`].
    pub fn forward_t(&self, cells: &Tensor, train: bool) -> Result<Tensor, NetError> {
        let mode = if train {
            ForwardMode::Train {
                dropout: self.cfg.dropout,
            }
        } else {
            ForwardMode::Eval
        };
        Ok(self.forward_detailed(cells, mode)?.descriptor)
    }

    /// Train-mode descriptors `[batch, output_dim]` with the autograd graph attached: call
    /// `loss.backward()` on anything computed from it and read gradients of [`Self::params`].
    pub fn forward_train(&self, cells: &Tensor) -> Result<Tensor, NetError> {
        self.forward_t(cells, true)
    }

    /// The forward pass with its intermediates. `cells`: `[batch, n_cells, 12]` raw.
    pub fn forward_detailed(
        &self,
        cells: &Tensor,
        mode: ForwardMode,
    ) -> Result<ForwardOutput, NetError> {
        self.forward_with(cells, mode, None)
    }

    /// [`Self::forward_detailed`] with the packed eval weights `frozen` (a [`crate::FrozenNet`]'s,
    /// packed from these very parameters); without them a fused CPU eval forward packs its
    /// weights itself.
    pub(crate) fn forward_with(
        &self,
        cells: &Tensor,
        mode: ForwardMode,
        frozen: Option<&PackedWeights>,
    ) -> Result<ForwardOutput, NetError> {
        let (b, n, c) = cells.dims3().map_err(|_| {
            NetError::InvalidInput(format!(
                "cells must be [batch, n_cells, 12], got {:?}",
                cells.dims()
            ))
        })?;
        if n != self.cfg.n_cells || c != 12 || b == 0 {
            return Err(NetError::InvalidInput(format!(
                "cells must be [batch, {}, 12], got {:?}",
                self.cfg.n_cells,
                cells.dims()
            )));
        }
        let (m, p) = match mode {
            ForwardMode::Eval => (Mode::Eval, 0.0),
            ForwardMode::Train { dropout } => (Mode::Train, dropout),
        };
        let step = match m {
            Mode::Train => {
                // Every BatchNorm runs once per forward and updates its running statistics.
                for n in self.batches_tracked.values() {
                    n.fetch_add(1, Ordering::Relaxed);
                }
                self.train_steps.fetch_add(1, Ordering::Relaxed)
            }
            Mode::Eval => 0,
        };
        // Each dropout site of this forward gets its own mask stream.
        let site = std::cell::Cell::new(0u64);
        let next_stream = || {
            site.set(site.get() + 1);
            (step << 16) | site.get()
        };
        let drop = |x: &Tensor| -> candle_core::Result<Tensor> {
            let stream = next_stream();
            match m {
                Mode::Train => layers::dropout(x, p, self.cfg.seed, stream),
                Mode::Eval => Ok(x.clone()),
            }
        };
        // The packed weights of a fused CPU eval forward (none: the candle composition).
        let fresh;
        let packs: Option<&PackedWeights> = match frozen {
            Some(p) if self.fused_cpu_eval(m) => Some(p),
            None if self.fused_cpu_eval(m) => {
                fresh = self.packed_weights(ndt_cpu::isa())?;
                Some(&fresh)
            }
            _ => None,
        };
        let cells = cells.to_dtype(DType::F32)?;
        let means = cells.narrow(2, 0, 3)?.contiguous()?; // [B, N, 3]
        let cov = (cells.narrow(2, 3, 9)? * self.cfg.cov_scale as f64)?; // [B, N, 9]

        // T-Net and the transform of the means (and optionally of the covariances).
        let (tnet_transform, means, cov) = match &self.tnet {
            Some(t) => {
                let tp = packs.and_then(|p| p.tnet.as_ref());
                let tr = self.tnet_forward(t, tp, &means, b, n, m)?; // [B, 3, 3]
                let means_t = means.matmul(&tr)?; // rows: mu . T
                let cov = if self.cfg.covariance_transform {
                    // C' = T^T C T per cell: M = C T, then (M^T T)^T = T^T C T.
                    let cm = cov.contiguous()?.reshape((b, n * 3, 3))?.matmul(&tr)?;
                    let mt = cm.reshape((b, n, 3, 3))?.transpose(2, 3)?.contiguous()?;
                    let mt = mt.reshape((b, n * 3, 3))?.matmul(&tr)?;
                    mt.reshape((b, n, 3, 3))?
                        .transpose(2, 3)?
                        .contiguous()?
                        .reshape((b, n, 9))?
                } else {
                    cov
                };
                (Some(tr), means_t, cov)
            }
            None => (None, means, cov),
        };
        let x = match self.cfg.input {
            InputMode::Full => Tensor::cat(&[&means, &cov], 2)?,
            InputMode::MeansOnly => means,
            InputMode::CovOnly => cov.contiguous()?,
        };
        let network_input = x.clone();
        let x = x.reshape((b * n, self.cfg.input.channels()))?;

        // conv1 + BN + ReLU -> F.
        let p1 = packs.and_then(|p| p.conv1.as_ref());
        let f0 = self.linear_bn_relu(&x, &self.conv1, &self.bn1, m, p1)?; // [B*N, d]

        // Post-norm transformer encoder layers.
        let mut h = f0.clone();
        let fused_layers = packs.and_then(|p| p.encoder.as_ref());
        let fused_eval = fused_layers.is_some();
        if let Some(layers) = fused_layers {
            // Plain slices from the first layer to the last (one copy in, one out).
            let mut hs = h.flatten_all()?.to_vec1::<f32>()?;
            let mut qkv = Vec::new();
            for w in layers {
                hs = crate::cpu_eval::encoder::encoder_layer(&hs, b, n, w, &mut qkv);
            }
            h = Tensor::from_vec(hs, (b * n, self.cfg.d_model), &self.device)?;
        }
        for layer in self.layers.iter().filter(|_| !fused_eval) {
            let heads = crate::mha::self_attention(
                &h,
                b,
                n,
                self.cfg.heads,
                &param(&layer.in_w, m),
                &param(&layer.in_b, m),
                p,
                self.cfg.seed,
                next_stream(),
                m,
                self.attention,
            )?; // [B*N, d], heads concatenated
            let (ow, ob) = (param(&layer.out_w, m), param(&layer.out_b, m));
            let (w1, b1) = (param(&layer.lin1.0, m), param(&layer.lin1.1, m));
            let (w2, b2) = (param(&layer.lin2.0, m), param(&layer.lin2.1, m));
            match m {
                Mode::Eval => {
                    // Residuals and biases are preloaded into the gemm destinations.
                    let x1 = gemm_fused(&heads, &ow.t()?, Init::BiasResidual(&ob, &h), false)?;
                    h = layers::layer_norm(&x1, &layer.norm1.0, &layer.norm1.1, m)?;
                    let ff = gemm_fused(&h, &w1.t()?, Init::Bias(&b1), true)?;
                    let x2 = gemm_fused(&ff, &w2.t()?, Init::BiasResidual(&b2, &h), false)?;
                    h = layers::layer_norm(&x2, &layer.norm2.0, &layer.norm2.1, m)?;
                }
                Mode::Train => {
                    let a = drop(&layers::linear(&heads, &ow, Some(&ob))?)?;
                    h = layers::layer_norm(&(h + a)?, &layer.norm1.0, &layer.norm1.1, m)?;
                    let ff = drop(&layers::linear_act(&h, &w1, Some(&b1), true)?)?;
                    let ff = drop(&layers::linear(&ff, &w2, Some(&b2))?)?;
                    h = layers::layer_norm(&(h + ff)?, &layer.norm2.0, &layer.norm2.1, m)?;
                }
            }
        }
        let d = self.cfg.d_model;
        let encoder = h.reshape((b, n, d))?;

        // Skip concat [F, encoder] -> conv2 + BN + ReLU.
        let cat = Tensor::cat(&[&f0, &h], 1)?; // [B*N, 2d]
        let p2 = packs.and_then(|p| p.conv2.as_ref());
        let feats = self.linear_bn_relu(&cat, &self.conv2, &self.bn2, m, p2)?; // [B*N, emb]

        let vp = packs.and_then(|p| p.vlad.as_ref());
        let descriptor = self.netvlad_forward(&feats, b, n, m, vp)?;
        Ok(ForwardOutput {
            tnet_transform,
            network_input,
            encoder,
            features: feats.reshape((b, n, self.cfg.emb_dims))?,
            descriptor,
        })
    }

    /// A copy of this network whose parameters share no storage with it (what a
    /// [`crate::FrozenNet`] owns).
    pub(crate) fn deep_copy(&self) -> Result<Self, NetError> {
        let tensors = self
            .specs
            .iter()
            .map(|s| self.vars[&s.name].as_detached_tensor().copy())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let mut copy =
            Self::from_tensors(self.cfg.clone(), &self.device, self.specs.clone(), tensors)?;
        copy.attention = self.attention;
        Ok(copy)
    }

    /// Whether a forward in mode `m` may take the fused CPU eval path of the encoder and the
    /// NetVLAD head (each also needs its sizes supported): eval, on the CPU, with
    /// [`AttentionImpl::Fused`] ([`AttentionImpl::Reference`] keeps the candle composition).
    fn fused_cpu_eval(&self, m: Mode) -> bool {
        m == Mode::Eval && self.device.is_cpu() && self.attention == AttentionImpl::Fused
    }

    /// Every packed eval stage of this network for the kernels of `level` (which must run on
    /// this CPU); stages whose widths the packed kernels do not take are `None`.
    pub(crate) fn packed_weights(&self, level: Isa) -> candle_core::Result<PackedWeights> {
        let v = |t: &Var| t.as_detached_tensor().flatten_all()?.to_vec1::<f32>();
        let ss = |bn: &BatchNorm| -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
            let (s, t) = bn.eval_scale_shift()?;
            Ok((s.to_vec1::<f32>()?, t.to_vec1::<f32>()?))
        };
        // Packed straight from the weight storage (no intermediate copy).
        let pack = |w: &Var| pack_out_in(level, &flat2(&w.as_detached_tensor())?, None);
        let bn_layer = |w: &Var, bn: &BatchNorm| -> candle_core::Result<Option<PackedBn>> {
            let out = w.dim(0)?;
            if !out.is_multiple_of(16) {
                return Ok(None);
            }
            let (s, t) = ss(bn)?;
            let rhs = pack_out_in(level, &flat2(&w.as_detached_tensor())?, Some(&s))?;
            Ok(Some(PackedBn { rhs, shift: t }))
        };
        let tnet = match &self.tnet {
            Some(t) => Some(TNetPacked {
                conv: [
                    (pack(&t.conv[0].0)?, v(&t.conv[0].1)?),
                    (pack(&t.conv[1].0)?, v(&t.conv[1].1)?),
                ],
                conv3: pack(&t.conv[2].0)?,
            }),
            None => None,
        };
        let c = &self.cfg;
        let encoder = if EncoderWeights::supports(c.d_model, c.heads, c.feed_forward) {
            let layer = |l: &EncoderLayer| -> candle_core::Result<EncoderWeights> {
                Ok(EncoderWeights {
                    heads: c.heads,
                    qkv: pack(&l.in_w)?,
                    qkv_b: v(&l.in_b)?,
                    out: pack(&l.out_w)?,
                    out_b: v(&l.out_b)?,
                    ff1: pack(&l.lin1.0)?,
                    ff1_b: v(&l.lin1.1)?,
                    ff2: pack(&l.lin2.0)?,
                    ff2_b: v(&l.lin2.1)?,
                    norm1: (v(&l.norm1.0)?, v(&l.norm1.1)?),
                    norm2: (v(&l.norm2.0)?, v(&l.norm2.1)?),
                    eps: layers::NORM_EPS as f32,
                })
            };
            Some(
                self.layers
                    .iter()
                    .map(layer)
                    .collect::<candle_core::Result<Vec<_>>>()?,
            )
        } else {
            None
        };
        let vl = &self.vlad;
        let (k, k16) = (c.clusters, c.clusters.div_ceil(16) * 16);
        // Soft-assignment weights padded to a multiple of 16 clusters: zero columns whose
        // shift is -inf, so their probability is 0.
        let (s1, t1) = ss(&vl.bn1)?;
        let cw = vl.cluster_w.as_detached_tensor(); // [emb, K]
        let (cw, s1) = if k16 > k {
            let pad = Tensor::zeros((c.emb_dims, k16 - k), DType::F32, cw.device())?;
            let mut s1 = s1;
            s1.resize(k16, 0.0);
            (Tensor::cat(&[&cw, &pad], 1)?, s1)
        } else {
            (cw, s1)
        };
        let mut t1 = t1;
        t1.resize(k16, f32::NEG_INFINITY);
        let vlad = Some(VladPacked {
            cluster: pack_in_out(level, &cw, Some(&s1))?,
            cluster_shift: t1,
            clusters: k,
            w2: v(&vl.cluster_w2)?,
            bn2: ss(&vl.bn2)?,
            gating: v(&vl.gating_w)?,
            gating_bn: ss(&vl.gating_bn)?,
        });
        Ok(PackedWeights {
            level,
            conv1: bn_layer(&self.conv1, &self.bn1)?,
            tnet,
            encoder,
            conv2: bn_layer(&self.conv2, &self.bn2)?,
            vlad,
        })
    }

    /// `relu(BN(x . W^T))` for a bias-free 1x1 convolution `W: [out, in, 1, 1]` followed by
    /// BatchNorm; in eval the BN is folded into the weights and bias of one fused gemm.
    fn linear_bn_relu(
        &self,
        x: &Tensor,
        w: &Var,
        bn: &BatchNorm,
        m: Mode,
        packed: Option<&PackedBn>,
    ) -> candle_core::Result<Tensor> {
        match (m, packed) {
            (Mode::Eval, Some(p)) => packed_linear(x, &p.rhs, &p.shift, true),
            (Mode::Eval, None) => {
                let (s, t) = bn.eval_scale_shift()?;
                crate::fused::linear_scaled(x, &flat2(&w.as_detached_tensor())?, &s, &t, true)
            }
            (Mode::Train, _) => bn.forward_act(&layers::linear(x, &param(w, m), None)?, m, true),
        }
    }

    /// T-Net: means `[B, N, 3]` -> transform `[B, 3, 3]` (= fc3 output + identity).
    fn tnet_forward(
        &self,
        t: &TNetParams,
        packed: Option<&TNetPacked>,
        means: &Tensor,
        b: usize,
        n: usize,
        m: Mode,
    ) -> candle_core::Result<Tensor> {
        let mut h = means.reshape((b * n, 3))?;
        for (i, (w, bias)) in t.conv[..2].iter().enumerate() {
            let (w, bias) = (param(w, m), param(bias, m));
            h = match (m, packed) {
                (Mode::Eval, Some(p)) => packed_linear(&h, &p.conv[i].0, &p.conv[i].1, true)?,
                (Mode::Eval, None) => gemm_fused(&h, &flat2(&w)?.t()?, Init::Bias(&bias), true)?,
                (Mode::Train, _) => layers::linear_act(&h, &w, Some(&bias), true)?,
            };
        }
        // max_n relu(h W^T + b) = relu(max_n(h W^T) + b): bias and ReLU on [B, 1024] only.
        let (w3, b3) = (param(&t.conv[2].0, m), param(&t.conv[2].1, m));
        // One op: the [B*N, 1024] product is never materialised (train_ops::linear_max; in
        // a fused CPU eval the packed cpu_eval::linear_max).
        let out3 = w3.dim(0)?;
        let pooled = if let (Mode::Eval, Some(p)) = (m, packed) {
            let k = p.conv3.k();
            let h = h.contiguous()?;
            let y = with_cpu_slice(&h, |hs| {
                crate::cpu_eval::linear_max(&hs[..b * n * k], b, n, &p.conv3)
            })?;
            Tensor::from_vec(y, (b, out3), &self.device)?
        } else {
            train_ops::linear_max(&h, &flat2(&w3)?, n)?
        };
        let mut g = train_ops::bias_act(&pooled, &b3, true)?; // [B, 1024]
        for (i, (w, bias)) in t.fc.iter().enumerate() {
            g = layers::linear_act(&g, &param(w, m), Some(&param(bias, m)), i < 2)?;
        }
        let eye = Tensor::eye(3, DType::F32, means.device())?.reshape((1, 9))?;
        g.broadcast_add(&eye)?.reshape((b, 3, 3))
    }

    /// [`Self::netvlad_forward`] in eval mode through [`crate::cpu_eval::vlad`].
    fn netvlad_eval_cpu(
        &self,
        feats: &Tensor,
        b: usize,
        n: usize,
        w: &VladPacked,
    ) -> candle_core::Result<Tensor> {
        let (f, k) = (self.cfg.emb_dims, self.cfg.clusters);
        let hidden = self.vlad.hidden1_w.as_detached_tensor().contiguous()?;
        let feats = feats.contiguous()?;
        let y = with_cpu_slice(&hidden, |h| {
            with_cpu_slice(&feats, |x| {
                crate::cpu_eval::vlad::netvlad(
                    &x[..b * n * f],
                    b,
                    n,
                    w,
                    &h[..f * k * self.cfg.output_dim],
                )
            })
        })??;
        Tensor::from_vec(y, (b, self.cfg.output_dim), &self.device)
    }

    /// NetVLADLoupe with intra-normalisation, L2 norm, hidden projection, BN and context gating:
    /// features `[B*N, emb]` -> `[B, output_dim]`.
    fn netvlad_forward(
        &self,
        feats: &Tensor,
        b: usize,
        n: usize,
        m: Mode,
        packed: Option<&VladPacked>,
    ) -> candle_core::Result<Tensor> {
        let v = &self.vlad;
        let (f, k) = (self.cfg.emb_dims, self.cfg.clusters);
        if let (Mode::Eval, Some(p)) = (m, packed) {
            return self.netvlad_eval_cpu(feats, b, n, p);
        }
        let act = match m {
            Mode::Eval => {
                // BN folded into the cluster weights: x . (W s) + t.
                let (s, t) = v.bn1.eval_scale_shift()?;
                let w = v.cluster_w.as_detached_tensor().broadcast_mul(&s)?;
                gemm_fused(feats, &w, Init::Bias(&t), false)?
            }
            Mode::Train => v.bn1.forward(&feats.matmul(&param(&v.cluster_w, m))?, m)?,
        }; // [B*N, K]
        let act = layers::softmax_last(&act, m)?.reshape((b, n, k))?;
        let a_sum = act.sum_keepdim(1)?; // [B, 1, K]
        let a = a_sum.broadcast_mul(&param(&v.cluster_w2, m))?; // [B, emb, K]
        let x = feats.reshape((b, n, f))?;
        // vlad[b, d, k] = sum_n x[b, n, d] act[b, n, k]
        let vlad = x.transpose(1, 2)?.matmul(&act)?; // [B, emb, K]
        let vlad = (vlad - a)?;
        let vlad = layers::l2_normalize(&vlad, 1)?; // intra-normalisation over emb
        let vlad = vlad.reshape((b, f * k))?; // row-major: index d * K + k
        let vlad = layers::l2_normalize(&vlad, 1)?;
        let vlad = vlad.matmul(&param(&v.hidden1_w, m))?; // [B, out]
        let vlad = v.bn2.forward(&vlad, m)?;
        let gates = vlad.matmul(&param(&v.gating_w, m))?;
        let gates = v.gating_bn.forward(&gates, m)?;
        let gates = candle_nn::ops::sigmoid(&gates)?;
        vlad.mul(&gates)
    }

    /// Copies `tensors` (official names, `module.` prefix already stripped) into the model after
    /// checking names and shapes; `path` names the source in errors.
    pub(crate) fn assign(
        &self,
        tensors: BTreeMap<String, Tensor>,
        path: &std::path::Path,
    ) -> Result<(), NetError> {
        // BatchNorm counters: i64 scalars (shape [] or [1]); absent in files written before they
        // were saved, which import as 0.
        let (found, tensors): (BTreeMap<String, Tensor>, BTreeMap<String, Tensor>) = tensors
            .into_iter()
            .partition(|(k, _)| self.batches_tracked.contains_key(k));
        let mut counters = BTreeMap::new();
        let mut bad_counters = Vec::new();
        for (name, t) in found {
            let v = (t.elem_count() == 1)
                .then(|| t.flatten_all()?.to_dtype(DType::I64)?.to_vec1::<i64>())
                .transpose()?;
            match v {
                Some(v) => {
                    counters.insert(name, v[0]);
                }
                _ => bad_counters.push(crate::MisShaped {
                    name,
                    expected: vec![],
                    found: t.dims().to_vec(),
                }),
            }
        }
        let expected = self.expected_shapes();
        let missing: Vec<String> = expected
            .keys()
            .filter(|k| !tensors.contains_key(*k))
            .cloned()
            .collect();
        let unexpected: Vec<String> = tensors
            .keys()
            .filter(|k| !expected.contains_key(*k))
            .cloned()
            .collect();
        let mis_shaped: Vec<crate::MisShaped> = tensors
            .iter()
            .filter_map(|(k, t)| {
                let e = expected.get(k)?;
                (t.dims() != e.as_slice()).then(|| crate::MisShaped {
                    name: k.clone(),
                    expected: e.clone(),
                    found: t.dims().to_vec(),
                })
            })
            .chain(bad_counters)
            .collect();
        if !(missing.is_empty() && unexpected.is_empty() && mis_shaped.is_empty()) {
            return Err(NetError::WeightMismatch {
                path: path.to_path_buf(),
                missing,
                unexpected,
                mis_shaped,
            });
        }
        for (name, t) in tensors {
            let t = t.to_dtype(DType::F32)?.to_device(&self.device)?;
            self.vars[&name].set(&t)?;
        }
        for (name, n) in &self.batches_tracked {
            n.store(counters.get(name).copied().unwrap_or(0), Ordering::Relaxed);
        }
        Ok(())
    }
}

/// The BatchNorm prefixes of `specs` (those with a running mean), in spec order.
fn batch_norm_prefixes(specs: &[ParamSpec]) -> impl Iterator<Item = &str> {
    specs
        .iter()
        .filter_map(|s| s.name.strip_suffix(".running_mean"))
}

/// A `[out, in, 1, 1]` (or `[out, 1, 1, in]`) convolution weight as the matrix `[out, in]`.
fn flat2(w: &Tensor) -> candle_core::Result<Tensor> {
    let out = w.dim(0)?;
    w.reshape((out, w.elem_count() / out))
}

/// Checks `batch` clouds of raw cells `[batch, n_cells, 12]`: the length and finite values
/// (an error names the cloud, cell and channel).
fn check_cells(cells: &[f32], batch: usize, n_cells: usize) -> Result<(), NetError> {
    let per = n_cells * 12;
    if batch == 0 || cells.len() != batch * per {
        return Err(NetError::InvalidInput(format!(
            "expected batch {batch} x n_cells {n_cells} x 12 = {} values, got {}",
            batch * per,
            cells.len()
        )));
    }
    if let Some(i) = cells.iter().position(|v| !v.is_finite()) {
        return Err(NetError::InvalidInput(format!(
            "non-finite value at cloud {}, cell {}, channel {}",
            i / per,
            (i % per) / 12,
            i % 12
        )));
    }
    Ok(())
}
