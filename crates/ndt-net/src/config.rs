//! [`NetConfig`]: every size and switch of the network, with the paper / official presets.

use serde::{Deserialize, Serialize};

use crate::NetError;

/// Which part of each NDT cell the network sees (paper Table II ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InputMode {
    /// Means and covariances: 12 input channels `[mu (3) | C row-major (9)]` (the paper's model).
    #[default]
    Full,
    /// Means only (ablation "-P"): 3 input channels.
    MeansOnly,
    /// Covariances only (ablation "-C"): 9 input channels.
    CovOnly,
}

impl InputMode {
    /// Number of per-cell input channels of conv1.
    pub fn channels(self) -> usize {
        match self {
            InputMode::Full => 12,
            InputMode::MeansOnly => 3,
            InputMode::CovOnly => 9,
        }
    }
}

/// A variant of the paper's Table II: the full model or one ablation, as a change of a
/// [`NetConfig`]. Its name is the paper's (`full`, `-P`, `-C`, `-noT`) and its file stem the
/// one `eval --ablations` looks for (`full`, `P`, `C`, `noT` `.safetensors`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ablation {
    /// The paper's model: means and covariances, with the T-Net.
    Full,
    /// "-P": means only.
    MeansOnly,
    /// "-C": covariances only.
    CovOnly,
    /// "-noT": no T-Net.
    NoTnet,
}

impl Ablation {
    /// Every variant, in the paper's Table II order.
    pub const ALL: [Ablation; 4] = [
        Ablation::MeansOnly,
        Ablation::CovOnly,
        Ablation::NoTnet,
        Ablation::Full,
    ];

    /// The file stem (and command-line name): `full`, `P`, `C`, `noT`.
    pub fn stem(self) -> &'static str {
        match self {
            Ablation::Full => "full",
            Ablation::MeansOnly => "P",
            Ablation::CovOnly => "C",
            Ablation::NoTnet => "noT",
        }
    }

    /// The Table II row name: `full`, `-P`, `-C`, `-noT`.
    pub fn name(self) -> &'static str {
        match self {
            Ablation::Full => "full",
            Ablation::MeansOnly => "-P",
            Ablation::CovOnly => "-C",
            Ablation::NoTnet => "-noT",
        }
    }

    /// The variant of a [`stem`](Self::stem), or `None`.
    pub fn from_stem(stem: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.stem() == stem)
    }

    /// `config` changed to this variant: the input channels and the T-Net switch. The full
    /// model sees means and covariances with the T-Net; -P drops the covariances, -noT the
    /// T-Net. -C drops the means and with them the T-Net unless `config` propagates the
    /// transform to the covariances (`covariance_transform`, paper eq. 4): the T-Net of the
    /// official network transforms only the means, so a covariance-only network has nothing
    /// for it to act on ([`NetConfig::validate`] refuses that combination).
    pub fn apply(self, config: &NetConfig) -> NetConfig {
        let mut c = config.clone();
        (c.input, c.tnet) = match self {
            Ablation::Full => (InputMode::Full, true),
            Ablation::MeansOnly => (InputMode::MeansOnly, true),
            Ablation::CovOnly => (InputMode::CovOnly, config.covariance_transform),
            Ablation::NoTnet => (InputMode::Full, false),
        };
        c
    }
}

/// Sizes and switches of the NDT-Transformer network.
///
/// Input is always `[batch, n_cells, 12]` cells `[mu | C]` with the covariance unscaled; the
/// network multiplies C by `cov_scale` itself. The defaults are [`NetConfig::paper`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NetConfig {
    /// Cells per cloud (sequence length). Paper: 2000.
    pub n_cells: usize,
    /// Transformer width (conv1 output). Paper: 256.
    pub d_model: usize,
    /// Attention heads; `d_model` must be divisible by it. Paper: 4.
    pub heads: usize,
    /// Transformer feed-forward width. Paper: 1024.
    pub feed_forward: usize,
    /// Number of post-norm transformer encoder layers. Paper: 3.
    pub layers: usize,
    /// conv2 output width = NetVLAD feature size. Paper: 1024.
    pub emb_dims: usize,
    /// NetVLAD clusters. Paper: 64.
    pub clusters: usize,
    /// Descriptor length. Paper: 256.
    pub output_dim: usize,
    /// Dropout probability of the transformer layers (attention weights, after attention, in and
    /// after the feed-forward). Paper: 0.1.
    pub dropout: f32,
    /// Factor applied to the 9 covariance values before the network. Official: 1000.
    pub cov_scale: f32,
    /// Which part of the cell the network sees.
    pub input: InputMode,
    /// Use the T-Net (`false` = ablation "-noT").
    pub tnet: bool,
    /// Propagate the T-Net transform to the covariance, C' = T^T C T (paper eq. 4). The official
    /// code has it OFF; official checkpoints need `false`.
    pub covariance_transform: bool,
    /// Seed of the weight initialisation and of the dropout masks.
    pub seed: u64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl NetConfig {
    /// The official full-size model (`official_full_state_dict_shapes.txt`, about 20.7 M params).
    pub fn paper() -> Self {
        Self {
            n_cells: 2000,
            d_model: 256,
            heads: 4,
            feed_forward: 1024,
            layers: 3,
            emb_dims: 1024,
            clusters: 64,
            output_dim: 256,
            dropout: 0.1,
            cov_scale: 1000.0,
            input: InputMode::Full,
            tnet: true,
            covariance_transform: false,
            seed: 0,
        }
    }

    /// A model trainable on a 2-core CPU: 1000 cells, d_model 64 with 2 heads (head dim 32),
    /// feed-forward 256, 2 layers, emb_dims 256, 16 clusters, 256-d descriptor (same length as the
    /// paper's so indexes and evaluation are shared). About 1.1 GFLOP per cloud forward (attention
    /// 0.5, the T-Net's fixed 1024-wide layer 0.28) and about 2.1 M parameters (0.8 M in the
    /// T-Net, 1 M in the NetVLAD projection); a 44-cloud training step is ~150 GFLOP.
    pub fn small() -> Self {
        Self {
            n_cells: 1000,
            d_model: 64,
            heads: 2,
            feed_forward: 256,
            layers: 2,
            emb_dims: 256,
            clusters: 16,
            output_dim: 256,
            ..Self::paper()
        }
    }

    /// The sizes of the golden checkpoint `official_small.pth.tar` (`official_small_config.json`):
    /// 64 cells, emb_dims 128, 2 layers, 8 clusters, 32-d output, paper transformer widths.
    pub fn official_small() -> Self {
        Self {
            n_cells: 64,
            emb_dims: 128,
            layers: 2,
            clusters: 8,
            output_dim: 32,
            ..Self::paper()
        }
    }

    /// Floating-point operations of one cloud's eval forward, counting 2 per multiply-add of
    /// every matmul (T-Net, conv1, attention projections, q k^T and p v, feed-forward, conv2,
    /// NetVLAD); elementwise work is not counted. Paper preset: about 25.0 GFLOP.
    pub fn forward_flops(&self) -> f64 {
        let n = self.n_cells as f64;
        let (d, ff, emb) = (
            self.d_model as f64,
            self.feed_forward as f64,
            self.emb_dims as f64,
        );
        let (k, out) = (self.clusters as f64, self.output_dim as f64);
        let tnet = if self.tnet {
            n * (3.0 * 64.0 + 64.0 * 128.0 + 128.0 * 1024.0)
                + (1024.0 * 512.0 + 512.0 * 256.0 + 256.0 * 9.0)
        } else {
            0.0
        };
        let conv1 = n * self.input.channels() as f64 * d;
        let layer = n * (4.0 * d * d + 2.0 * d * ff) + 2.0 * n * n * d;
        let conv2 = n * 2.0 * d * emb;
        let vlad = 2.0 * n * emb * k + emb * k * out + out * out;
        2.0 * (tnet + conv1 + self.layers as f64 * layer + conv2 + vlad)
    }

    /// A lower bound of the parameter count (the quadratic terms: attention projections and
    /// feed-forward of every layer, conv2, NetVLAD's cluster and hidden weights, the gating),
    /// saturating. Every other tensor is at most linear in one of these sizes or of fixed size,
    /// so the network [`crate::NdtTransformer::new`] builds is within a small factor of it
    /// (plus the T-Net's fixed 0.8 M): a weight file must hold at least this many parameters.
    pub fn min_parameters(&self) -> u128 {
        let (d, ff, emb) = (
            self.d_model as u128,
            self.feed_forward as u128,
            self.emb_dims as u128,
        );
        let (k, out, layers) = (
            self.clusters as u128,
            self.output_dim as u128,
            self.layers as u128,
        );
        let layer = (3 * d)
            .saturating_mul(d)
            .saturating_add((2 * d).saturating_mul(ff));
        layers
            .saturating_mul(layer)
            .saturating_add(emb.saturating_mul(d))
            .saturating_add(k.saturating_mul(emb).saturating_mul(out))
            .saturating_add(emb.saturating_mul(k))
            .saturating_add(out.saturating_mul(out))
    }

    /// Head dimension `d_model / heads`.
    pub fn head_dim(&self) -> usize {
        self.d_model / self.heads.max(1)
    }

    /// Checks that the sizes describe a network.
    pub fn validate(&self) -> Result<(), NetError> {
        let bad = |m: String| Err(NetError::InvalidConfig(m));
        for (name, v) in [
            ("n_cells", self.n_cells),
            ("d_model", self.d_model),
            ("heads", self.heads),
            ("feed_forward", self.feed_forward),
            ("layers", self.layers),
            ("emb_dims", self.emb_dims),
            ("clusters", self.clusters),
            ("output_dim", self.output_dim),
        ] {
            if v == 0 {
                return bad(format!("{name} must be > 0"));
            }
        }
        if self.n_cells < 2 {
            return bad("n_cells must be >= 2 (BatchNorm statistics)".into());
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return bad(format!(
                "d_model {} is not divisible by heads {}",
                self.d_model, self.heads
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(format!("dropout {} must be in [0, 1)", self.dropout));
        }
        if !self.cov_scale.is_finite() {
            return bad("cov_scale must be finite".into());
        }
        if self.input == InputMode::CovOnly && self.tnet && !self.covariance_transform {
            return bad(
                "input cov_only with tnet on needs covariance_transform (the T-Net only \
                 transforms means, which cov_only does not use); set tnet = false"
                    .into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every Table II variant of every preset, with and without the covariance transform, is a
    /// config the network accepts, and changes only what its name says.
    #[test]
    fn every_ablation_of_every_preset_validates() {
        for base in [
            NetConfig::paper(),
            NetConfig::small(),
            NetConfig::official_small(),
        ] {
            for covariance_transform in [false, true] {
                let base = NetConfig {
                    covariance_transform,
                    ..base.clone()
                };
                for a in Ablation::ALL {
                    let c = a.apply(&base);
                    assert!(
                        c.validate().is_ok(),
                        "{a:?} of {base:?}: {:?}",
                        c.validate()
                    );
                    assert_eq!(Ablation::from_stem(a.stem()), Some(a));
                    let expected_input = match a {
                        Ablation::MeansOnly => InputMode::MeansOnly,
                        Ablation::CovOnly => InputMode::CovOnly,
                        Ablation::Full | Ablation::NoTnet => InputMode::Full,
                    };
                    assert_eq!(c.input, expected_input, "{a:?}");
                    let expected_tnet = match a {
                        Ablation::Full | Ablation::MeansOnly => true,
                        Ablation::CovOnly => covariance_transform,
                        Ablation::NoTnet => false,
                    };
                    assert_eq!(c.tnet, expected_tnet, "{a:?}");
                    assert_eq!(
                        NetConfig {
                            input: base.input,
                            tnet: base.tnet,
                            ..c
                        },
                        base,
                        "{a:?} changed more than input and tnet"
                    );
                }
            }
        }
        assert_eq!(Ablation::from_stem("-P"), None);
    }
}
