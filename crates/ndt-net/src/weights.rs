//! Weight files: import of the official PyTorch checkpoint (`.pth.tar` zip archive with a
//! `state_dict`, or a safetensors file with the official names), our own safetensors files
//! with the [`NetConfig`] JSON in the metadata, and the export back to an official-style
//! `.pth.tar` (`pth.rs`); both written atomically. Every file holds the BatchNorm
//! `num_batches_tracked` counters, so PyTorch loads it with `strict=True`.
//!
//! Sizes: a safetensors header length is checked against the file size before it is read (and
//! capped at 100 MB); tensor data is bounded by the file (the `safetensors` crate checks every
//! offset). A file without our config metadata is read with the config the caller gives, else
//! the paper's; broken config metadata is an error. A `.pth.tar` is checked by `pth_check`
//! (entry sizes, the pickle decoded by `ndt-pickle` within its expansion budget, tensor extents
//! against their storages) before candle's reader, which is not bounded, sees it.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use candle_core::{Device, Tensor};

use crate::{NdtTransformer, NetConfig, NetError};

/// Safetensors metadata key holding the [`NetConfig`] as JSON.
pub const CONFIG_METADATA_KEY: &str = "ndt_net_config";

/// Container format of a weight file, sniffed from its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    /// PyTorch >= 1.6 `torch.save` zip archive.
    TorchZip,
    /// Legacy PyTorch pickle stream (not a zip).
    TorchLegacy,
    /// safetensors.
    Safetensors,
}

fn sniff(path: &Path) -> Result<Format, NetError> {
    let io = |source| NetError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut head = [0u8; 9];
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut got = 0;
    while got < head.len() {
        let k = f.read(&mut head[got..]).map_err(io)?;
        if k == 0 {
            break;
        }
        got += k;
    }
    if got >= 4 && head[..4] == *b"PK\x03\x04" {
        Ok(Format::TorchZip)
    } else if got >= 2 && head[0] == 0x80 && (2..=5).contains(&head[1]) {
        Ok(Format::TorchLegacy)
    } else if got == 9 && head[8] == b'{' {
        Ok(Format::Safetensors)
    } else {
        Err(NetError::BadWeightFile {
            path: path.to_path_buf(),
            reason: "neither a PyTorch zip checkpoint nor a safetensors file".into(),
        })
    }
}

/// Official names: strips a DataParallel `module.` prefix.
fn official_names(tensors: Vec<(String, Tensor)>) -> BTreeMap<String, Tensor> {
    tensors
        .into_iter()
        .map(|(k, t)| (k.strip_prefix("module.").unwrap_or(&k).to_string(), t))
        .collect()
}

/// Reads every tensor of a weight file (official names), CPU tensors.
fn read_tensors(path: &Path) -> Result<BTreeMap<String, Tensor>, NetError> {
    let wf = |source| NetError::WeightFile {
        path: path.to_path_buf(),
        source,
    };
    let raw = match sniff(path)? {
        Format::TorchLegacy => {
            return Err(NetError::LegacyTorchFormat {
                path: path.to_path_buf(),
            });
        }
        Format::TorchZip => {
            // Bounded first: candle's reader is not (memo copies, declared lengths, shapes).
            crate::pth_check::check_torch_zip(path)?;
            let mut t = candle_core::pickle::read_all_with_key(path, Some("state_dict"));
            // A bare state_dict (torch.save(model.state_dict())) has no "state_dict" key.
            if (t.is_err() || matches!(&t, Ok(v) if v.is_empty()))
                && let Ok(bare) = candle_core::pickle::read_all(path)
                && !bare.is_empty()
            {
                t = Ok(bare);
            }
            t.map_err(wf)?
        }
        Format::Safetensors => candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(wf)?
            .into_iter()
            .collect(),
    };
    if raw.is_empty() {
        return Err(NetError::BadWeightFile {
            path: path.to_path_buf(),
            reason: "no tensors found (expected a `state_dict`)".into(),
        });
    }
    Ok(official_names(raw))
}

impl NdtTransformer {
    /// Builds a network for `cfg` and fills it from an official checkpoint: a PyTorch `.pth.tar`
    /// (`{'state_dict': ...}`, zip format) or a safetensors file with the official names. No
    /// random initialisation is run: every tensor comes from the file, or this fails.
    pub fn from_official(
        path: impl AsRef<Path>,
        cfg: NetConfig,
        device: &Device,
    ) -> Result<Self, NetError> {
        let path = path.as_ref();
        if let Some(bytes) = file_shortfall(path, &cfg)? {
            return Err(NetError::TooSmallForConfig {
                path: path.to_path_buf(),
                config: config_summary(&cfg),
                min_parameters: cfg.min_parameters(),
                bytes,
            });
        }
        let net = Self::zeroed_for_import(cfg, device)?;
        net.import_weights(path)?;
        Ok(net)
    }

    /// Overwrites every tensor from a weight file (official `.pth.tar` or safetensors, official
    /// names and shapes). Fails, changing nothing, if any tensor is missing, unexpected or
    /// mis-shaped; the error lists them all.
    pub fn import_weights(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let path = path.as_ref();
        let tensors = read_tensors(path)?;
        self.assign(tensors, path)
    }

    /// Saves every tensor of [`Self::state_dict`] (parameters, BatchNorm running statistics
    /// and `num_batches_tracked` counters, official names) as safetensors with the config JSON
    /// under [`CONFIG_METADATA_KEY`]. Atomic: written to a temporary file in the same
    /// directory, then renamed.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let path = path.as_ref();
        let cfg_json =
            serde_json::to_string(self.config()).map_err(|e| NetError::BadWeightFile {
                path: path.to_path_buf(),
                reason: format!("cannot serialise config: {e}"),
            })?;
        let tensors = self.state_dict()?;
        let meta = HashMap::from([(CONFIG_METADATA_KEY.to_string(), cfg_json)]);
        let bytes =
            safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
                .map_err(|e| NetError::BadWeightFile {
                    path: path.to_path_buf(),
                    reason: format!("cannot serialise tensors: {e}"),
                })?;
        write_atomic(path, &bytes)
    }

    /// Writes an official-style PyTorch checkpoint (`torch.save` zip format, `{'epoch': 0,
    /// 'iter': 0, 'state_dict': ...}`, PyTorch 1.6+ layout) of [`Self::state_dict`]: the
    /// official model loads it with `load_state_dict(checkpoint['state_dict'], strict=True)`,
    /// and [`Self::import_weights`] reads it back bit for bit. Atomic, like [`Self::save`].
    pub fn export_pth(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let path = path.as_ref();
        let bytes = crate::pth::checkpoint_bytes(&self.state_dict()?, path)?;
        write_atomic(path, &bytes)
    }

    /// Loads a file written by [`Self::save`]: the config from its metadata, then every tensor.
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<Self, NetError> {
        let path = path.as_ref();
        let cfg = read_config(path)?;
        check_file_holds(path, &cfg)?;
        let net = Self::zeroed_for_import(cfg, device)?;
        net.import_weights(path)?;
        Ok(net)
    }
}

/// The [`NetConfig`] stored in the metadata of a safetensors file written by
/// [`NdtTransformer::save`].
pub fn read_config(path: impl AsRef<Path>) -> Result<NetConfig, NetError> {
    let path = path.as_ref();
    stored_config_of(path)?.ok_or_else(|| NetError::BadWeightFile {
        path: path.to_path_buf(),
        reason: format!(
            "no `{CONFIG_METADATA_KEY}` metadata (not written by ndt-net; use \
             NdtTransformer::from_official with an explicit NetConfig)"
        ),
    })
}

/// The config in a safetensors file's metadata: `None` if the metadata has no
/// [`CONFIG_METADATA_KEY`], an error if the file is no safetensors file or the config there is
/// broken (bad JSON, invalid values). The declared header length is checked against the file
/// size before it is read.
pub(crate) fn stored_config_of(path: &Path) -> Result<Option<NetConfig>, NetError> {
    let bad = |reason: String| NetError::BadWeightFile {
        path: path.to_path_buf(),
        reason,
    };
    let io = |source| NetError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let file_len = f.metadata().map_err(io)?.len();
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(io)?;
    let n = u64::from_le_bytes(len);
    if n > 100_000_000 {
        return Err(bad("not a safetensors file (header too large)".into()));
    }
    if n > file_len.saturating_sub(8) {
        return Err(bad(format!(
            "truncated safetensors file: the header declares {n} bytes, the file holds {}",
            file_len.saturating_sub(8)
        )));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).map_err(io)?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("bad safetensors header: {e}")))?;
    let Some(stored) = header
        .get("__metadata__")
        .and_then(|m| m.get(CONFIG_METADATA_KEY))
    else {
        return Ok(None);
    };
    let broken = |e: String| {
        bad(format!(
            "bad `{CONFIG_METADATA_KEY}` metadata ({e}); pass the network config yourself \
             (--net-config on the command line)"
        ))
    };
    let text = stored
        .as_str()
        .ok_or_else(|| broken("not a JSON string".into()))?;
    let cfg: NetConfig = serde_json::from_str(text).map_err(|e| broken(e.to_string()))?;
    cfg.validate().map_err(|e| broken(e.to_string()))?;
    Ok(Some(cfg))
}

/// Refuses, before a network is built, a config whose parameters (at least
/// [`NetConfig::min_parameters`], of 2 bytes each at the least) cannot be in the file at
/// `path`: a config of a few bytes (e.g. in a file's metadata) must not allocate gigabytes.
fn check_file_holds(path: &Path, cfg: &NetConfig) -> Result<(), NetError> {
    match file_shortfall(path, cfg)? {
        None => Ok(()),
        Some(len) => Err(NetError::BadWeightFile {
            path: path.to_path_buf(),
            reason: format!(
                "the weights do not match the network config ({}): it has at least {} \
                 parameters, more than the file's {len} bytes hold; pass the network config \
                 (--net-config)",
                config_summary(cfg),
                cfg.min_parameters()
            ),
        }),
    }
}

/// The file's length when it is too small for `cfg`'s parameters at 2 bytes each (the
/// smallest dtype a weight file can use), `None` when it could hold them.
fn file_shortfall(path: &Path, cfg: &NetConfig) -> Result<Option<u64>, NetError> {
    let len = std::fs::metadata(path)
        .map_err(|source| NetError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .len();
    let need = cfg.min_parameters().saturating_mul(2);
    Ok((need > u128::from(len)).then_some(len))
}

/// The sizes of `cfg` that set its parameter count, for messages.
fn config_summary(cfg: &NetConfig) -> String {
    format!(
        "d_model {}, feed_forward {}, layers {}, emb_dims {}, clusters {}, output_dim {}",
        cfg.d_model, cfg.feed_forward, cfg.layers, cfg.emb_dims, cfg.clusters, cfg.output_dim
    )
}

/// Writes `bytes` to `path` atomically ([`ndt_fs::write`]).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NetError> {
    ndt_fs::write(path, bytes).map_err(|e| NetError::Io {
        path: e.path,
        source: e.source,
    })
}
