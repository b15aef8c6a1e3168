//! The parameter list of a [`NetConfig`]: official `state_dict` names, official shapes, and the
//! PyTorch-like initialisation of a fresh model.
//!
//! Tensors are stored in exactly the official layout (1x1 convolutions keep their
//! `[out, in, 1, 1]` / `[64, 1, 1, 3]` shapes, NetVLAD matrices are `[in, out]`), so official
//! checkpoints, our safetensors files and gradients all share names and shapes.

use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::NetConfig;

/// How a fresh tensor is initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Init {
    /// All zeros.
    Zeros,
    /// All ones.
    Ones,
    /// Uniform in `[-b, b]` (PyTorch's Linear/Conv default with `b = 1/sqrt(fan_in)`).
    Uniform(f64),
    /// Normal with mean 0 and this standard deviation (NetVLAD's `randn / sqrt(feature)`).
    Normal(f64),
}

/// Whether a tensor is trained by the optimizer or is a BatchNorm running statistic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// Receives gradients.
    Trainable,
    /// BatchNorm running mean / var, updated by train-mode forwards.
    Buffer,
}

/// One tensor of the model.
#[derive(Debug, Clone)]
pub(crate) struct ParamSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub init: Init,
    pub kind: Kind,
}

struct Specs(Vec<ParamSpec>);

impl Specs {
    fn push(&mut self, name: &str, shape: &[usize], init: Init, kind: Kind) {
        self.0.push(ParamSpec {
            name: name.to_string(),
            shape: shape.to_vec(),
            init,
            kind,
        });
    }
    fn trainable(&mut self, name: &str, shape: &[usize], init: Init) {
        self.push(name, shape, init, Kind::Trainable);
    }
    /// PyTorch Linear / Conv default: weight and bias uniform(+-1/sqrt(fan_in)).
    fn linear(&mut self, prefix: &str, w_shape: &[usize], bias: bool) {
        let fan_in: usize = w_shape[1..].iter().product();
        let b = 1.0 / (fan_in as f64).sqrt();
        self.trainable(&format!("{prefix}.weight"), w_shape, Init::Uniform(b));
        if bias {
            self.trainable(&format!("{prefix}.bias"), &w_shape[..1], Init::Uniform(b));
        }
    }
    fn batch_norm(&mut self, prefix: &str, c: usize) {
        self.trainable(&format!("{prefix}.weight"), &[c], Init::Ones);
        self.trainable(&format!("{prefix}.bias"), &[c], Init::Zeros);
        self.push(
            &format!("{prefix}.running_mean"),
            &[c],
            Init::Zeros,
            Kind::Buffer,
        );
        self.push(
            &format!("{prefix}.running_var"),
            &[c],
            Init::Ones,
            Kind::Buffer,
        );
    }
    fn layer_norm(&mut self, prefix: &str, c: usize) {
        self.trainable(&format!("{prefix}.weight"), &[c], Init::Ones);
        self.trainable(&format!("{prefix}.bias"), &[c], Init::Zeros);
    }
}

/// Name prefix of the T-Net (PointNet STN3d without BatchNorm).
pub(crate) const TNET: &str = "Transformer.point_trans";
/// Name prefix of the transformer encoder layers.
pub(crate) const ENCODER: &str = "Transformer.transformer_encoder.layers";

/// Every tensor of the model described by `cfg`, in a fixed order.
pub(crate) fn param_specs(cfg: &NetConfig) -> Vec<ParamSpec> {
    let mut s = Specs(Vec::new());
    let d = cfg.d_model;
    if cfg.tnet {
        s.linear(&format!("{TNET}.conv1"), &[64, 1, 1, 3], true);
        s.linear(&format!("{TNET}.conv2"), &[128, 64, 1, 1], true);
        s.linear(&format!("{TNET}.conv3"), &[1024, 128, 1, 1], true);
        s.linear(&format!("{TNET}.fc1"), &[512, 1024], true);
        s.linear(&format!("{TNET}.fc2"), &[256, 512], true);
        // fc3 starts at zero: the initial transform is the identity.
        s.trainable(&format!("{TNET}.fc3.weight"), &[9, 256], Init::Zeros);
        s.trainable(&format!("{TNET}.fc3.bias"), &[9], Init::Zeros);
    }
    s.linear("Transformer.conv1", &[d, cfg.input.channels(), 1, 1], false);
    s.batch_norm("Transformer.bn1", d);
    s.linear("Transformer.conv2", &[cfg.emb_dims, 2 * d, 1, 1], false);
    s.batch_norm("Transformer.bn2", cfg.emb_dims);
    for i in 0..cfg.layers {
        let p = format!("{ENCODER}.{i}");
        // nn.MultiheadAttention: xavier_uniform in_proj, zero biases.
        let xavier = (6.0 / (d + 3 * d) as f64).sqrt();
        s.trainable(
            &format!("{p}.self_attn.in_proj_weight"),
            &[3 * d, d],
            Init::Uniform(xavier),
        );
        s.trainable(
            &format!("{p}.self_attn.in_proj_bias"),
            &[3 * d],
            Init::Zeros,
        );
        s.linear(&format!("{p}.self_attn.out_proj"), &[d, d], false);
        s.trainable(&format!("{p}.self_attn.out_proj.bias"), &[d], Init::Zeros);
        s.linear(&format!("{p}.linear1"), &[cfg.feed_forward, d], true);
        s.linear(&format!("{p}.linear2"), &[d, cfg.feed_forward], true);
        s.layer_norm(&format!("{p}.norm1"), d);
        s.layer_norm(&format!("{p}.norm2"), d);
    }
    let (f, k, o) = (cfg.emb_dims, cfg.clusters, cfg.output_dim);
    let sf = 1.0 / (f as f64).sqrt();
    s.trainable("net_vlad.cluster_weights", &[f, k], Init::Normal(sf));
    s.trainable("net_vlad.cluster_weights2", &[1, f, k], Init::Normal(sf));
    s.trainable("net_vlad.hidden1_weights", &[k * f, o], Init::Normal(sf));
    s.batch_norm("net_vlad.bn1", k);
    s.batch_norm("net_vlad.bn2", o);
    s.trainable(
        "net_vlad.context_gating.gating_weights",
        &[o, o],
        Init::Normal(1.0 / (o as f64).sqrt()),
    );
    s.batch_norm("net_vlad.context_gating.bn1", o);
    s.0
}

/// Creates the initial value of every spec, deterministically from `seed` (one ChaCha stream per
/// tensor, keyed by its position, so adding a tensor does not change the others).
pub(crate) fn init_tensors(
    specs: &[ParamSpec],
    seed: u64,
    device: &Device,
) -> candle_core::Result<Vec<Tensor>> {
    specs
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let n: usize = spec.shape.iter().product();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(i as u64);
            let data: Vec<f32> = match spec.init {
                Init::Zeros => vec![0.0; n],
                Init::Ones => vec![1.0; n],
                Init::Uniform(b) => (0..n).map(|_| rng.random_range(-b..=b) as f32).collect(),
                Init::Normal(sd) => (0..n).map(|_| (sd * std_normal(&mut rng)) as f32).collect(),
            };
            Tensor::from_vec(data, spec.shape.as_slice(), device)?.to_dtype(DType::F32)
        })
        .collect()
}

/// A standard normal sample (Box-Muller).
fn std_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}
