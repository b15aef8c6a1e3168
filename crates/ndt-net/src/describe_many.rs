//! [`describe_many`]: eval-mode descriptors of many clouds, `batch` clouds per forward, the
//! next batch loaded (in parallel, rayon) on a background thread while the current one runs;
//! and [`open_weights`]: a network from any weight file (own safetensors with its config, or an
//! official checkpoint with a given config).

use std::path::Path;

use candle_core::Device;
use rayon::prelude::*;

use ndt_core::NdtCell;

use crate::{CellBatch, Describe, NdtTransformer, NetConfig, NetError};

/// Descriptors `[count, output_dim]` (row-major) of clouds `0..count`.
///
/// `load(i)` returns the cells of cloud `i` (a [`crate::FrozenNet`] or an [`NdtTransformer`]
/// describes them); its errors are returned as they are, and a cloud with a cell count other
/// than the network's is a [`NetError::CellCount`] naming the cloud. `batch` clouds go through
/// one forward (parallelism comes from the matrix products, so loading is the only nested work).
/// `progress(done)` is called after every batch with the number of clouds described so far.
/// Stops at the first error.
pub fn describe_many<E, L, P>(
    net: &(impl Describe + ?Sized),
    count: usize,
    batch: usize,
    load: L,
    mut progress: P,
) -> Result<Vec<f32>, E>
where
    E: From<NetError> + Send,
    L: Fn(usize) -> Result<Vec<NdtCell>, E> + Sync,
    P: FnMut(usize),
{
    let n_cells = net.config().n_cells;
    let batch = batch.max(1);
    let mut rows = Vec::with_capacity(count * net.config().output_dim);
    let load = &load;
    std::thread::scope(|s| -> Result<(), E> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<CellBatch, E>>(1);
        s.spawn(move || {
            for start in (0..count).step_by(batch) {
                let end = (start + batch).min(count);
                let loaded: Result<Vec<Vec<NdtCell>>, E> =
                    (start..end).into_par_iter().map(load).collect();
                let msg = loaded.and_then(|clouds| {
                    let mut cells = CellBatch::with_capacity(n_cells, clouds.len());
                    for (i, cloud) in clouds.iter().enumerate() {
                        cells.push(cloud).map_err(|e| match e {
                            NetError::CellCount {
                                found, expected, ..
                            } => E::from(NetError::CellCount {
                                cloud: start + i,
                                found,
                                expected,
                            }),
                            other => E::from(other),
                        })?;
                    }
                    Ok(cells)
                });
                let failed = msg.is_err();
                if tx.send(msg).is_err() || failed {
                    break;
                }
            }
        });
        let mut done = 0;
        for msg in rx {
            let cells = msg?;
            rows.extend(net.describe(&cells)?);
            done += cells.clouds();
            progress(done);
        }
        Ok(())
    })?;
    Ok(rows)
}

/// A network preset by name: `paper`, `small`, `official-small` (or `official_small`).
pub fn preset(name: &str) -> Option<NetConfig> {
    match name {
        "paper" => Some(NetConfig::paper()),
        "small" => Some(NetConfig::small()),
        "official-small" | "official_small" => Some(NetConfig::official_small()),
        _ => None,
    }
}

/// The largest `--net-config` JSON file read (a config is a few hundred bytes).
pub const MAX_NET_CONFIG_FILE_BYTES: u64 = 1 << 20;

/// Parses a `--net-config` value: a preset name ([`preset`]), inline JSON (`{...}`, missing
/// fields take the paper's values) or the path of a JSON file of a [`NetConfig`] (at most
/// [`MAX_NET_CONFIG_FILE_BYTES`]). Validated; every error names the file (or says the JSON was
/// inline).
pub fn parse_net_config(spec: &str) -> Result<NetConfig, NetError> {
    if let Some(cfg) = preset(spec) {
        return Ok(cfg);
    }
    let bad = |m: String| NetError::InvalidConfig(m);
    let (text, source) = if spec.trim_start().starts_with('{') {
        (spec.to_string(), "inline --net-config JSON".to_string())
    } else {
        let path = Path::new(spec);
        let io = |source| NetError::Io {
            path: path.to_path_buf(),
            source,
        };
        let meta = match std::fs::metadata(path) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(bad(format!(
                    "{spec:?} is neither a preset (paper, small, official-small), inline JSON nor \
                     an existing JSON file"
                )));
            }
            Err(e) => return Err(io(e)),
        };
        if meta.len() > MAX_NET_CONFIG_FILE_BYTES {
            return Err(bad(format!(
                "{spec}: {} bytes is too large for a network config JSON (at most {} bytes)",
                meta.len(),
                MAX_NET_CONFIG_FILE_BYTES
            )));
        }
        (std::fs::read_to_string(path).map_err(io)?, spec.to_string())
    };
    let cfg: NetConfig =
        serde_json::from_str(&text).map_err(|e| bad(format!("{source}: bad config JSON: {e}")))?;
    cfg.validate().map_err(|e| match e {
        NetError::InvalidConfig(m) => bad(format!("{source}: {m}")),
        other => other,
    })?;
    Ok(cfg)
}

/// Whether `path` looks like a safetensors file (a little-endian header length, then `{`).
fn is_safetensors(path: &Path) -> Result<bool, NetError> {
    use std::io::Read;
    let mut head = [0u8; 9];
    let mut f = std::fs::File::open(path).map_err(|source| NetError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(source) => {
                return Err(NetError::Io {
                    path: path.to_path_buf(),
                    source,
                });
            }
        }
    }
    Ok(n == 9 && head[8] == b'{')
}

/// A network from any weight file.
///
/// - safetensors written by [`NdtTransformer::save`] (config in its metadata): that config,
///   unless `config` is given, which then must match the file's tensors;
/// - anything else (official `.pth.tar`, safetensors with the official names and no config):
///   `config`, or [`NetConfig::paper`] when `None`; weights that do not fit the paper config then
///   fail with [`NetError::NoStoredConfig`], which says to pass the config (a file too small
///   for the paper network fails so before that network is built);
/// - safetensors whose config metadata is broken: an error (pass `config` to override).
///
/// Every tensor is checked by name and shape ([`NdtTransformer::import_weights`]).
pub fn open_weights(
    path: impl AsRef<Path>,
    config: Option<NetConfig>,
    device: &Device,
) -> Result<NdtTransformer, NetError> {
    let path = path.as_ref();
    let stored = if config.is_none() {
        stored_config(path)?
    } else {
        None
    };
    match (config, stored) {
        (Some(cfg), _) => NdtTransformer::from_official(path, cfg, device),
        (None, Some(_)) => NdtTransformer::load(path, device),
        (None, None) => {
            NdtTransformer::from_official(path, NetConfig::paper(), device).map_err(|e| match e {
                NetError::WeightMismatch { .. } | NetError::TooSmallForConfig { .. } => {
                    NetError::NoStoredConfig {
                        path: path.to_path_buf(),
                        tried: "paper".into(),
                        mismatch: Box::new(e),
                    }
                }
                other => other,
            })
        }
    }
}

/// The [`NetConfig`] that [`open_weights`] builds for `path` and `config`, read without loading
/// any tensor: `config` when given, else the config in the file's metadata, else
/// [`NetConfig::paper`]. Lets a cell sampler take its `n_cells` from the model it feeds.
pub fn weights_config(
    path: impl AsRef<Path>,
    config: Option<NetConfig>,
) -> Result<NetConfig, NetError> {
    match config {
        Some(cfg) => Ok(cfg),
        None => Ok(stored_config(path.as_ref())?.unwrap_or_else(NetConfig::paper)),
    }
}

/// The config in the metadata of a safetensors file written by [`NdtTransformer::save`], if it
/// is one: `None` for other files and for safetensors without config metadata, an error for
/// broken config metadata (never silently replaced by the paper config).
fn stored_config(path: &Path) -> Result<Option<NetConfig>, NetError> {
    if is_safetensors(path)? {
        crate::weights::stored_config_of(path)
    } else {
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> NetConfig {
        NetConfig {
            n_cells: 8,
            d_model: 8,
            heads: 2,
            feed_forward: 16,
            layers: 1,
            emb_dims: 16,
            clusters: 4,
            output_dim: 4,
            ..NetConfig::paper()
        }
    }

    fn cloud(i: usize) -> Vec<NdtCell> {
        (0..8)
            .map(|c| {
                let row: [f64; 12] = std::array::from_fn(|k| {
                    let j = c * 12 + k;
                    ((i * 31 + j * 7) % 13) as f64 * 0.1 + if k >= 3 { 0.01 } else { 0.0 }
                });
                NdtCell::from_row12(&row, 4)
            })
            .collect()
    }

    #[test]
    fn batches_give_the_rows_of_single_forwards() -> Result<(), NetError> {
        let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
        let mut seen = Vec::new();
        let rows = describe_many::<NetError, _, _>(&net, 5, 2, |i| Ok(cloud(i)), |d| seen.push(d))?;
        assert_eq!(seen, vec![2, 4, 5]);
        assert_eq!(rows.len(), 5 * 4);
        for i in 0..5 {
            let one = net.describe(&CellBatch::one(&cloud(i)))?;
            for (a, b) in rows[i * 4..(i + 1) * 4].iter().zip(&one) {
                assert!((a - b).abs() <= 1e-5, "cloud {i}: {a} vs {b}");
            }
        }
        Ok(())
    }

    #[test]
    fn a_cloud_of_the_wrong_length_is_named() -> Result<(), NetError> {
        let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
        let err = describe_many::<NetError, _, _>(
            &net,
            3,
            4,
            |i| {
                Ok(if i == 2 {
                    cloud(i)[..1].to_vec()
                } else {
                    cloud(i)
                })
            },
            |_| {},
        )
        .expect_err("wrong length");
        assert!(
            matches!(
                err,
                NetError::CellCount {
                    cloud: 2,
                    found: 1,
                    expected: 8
                }
            ),
            "{err}"
        );
        Ok(())
    }

    #[test]
    fn net_config_from_preset_json_or_error() -> Result<(), NetError> {
        assert_eq!(parse_net_config("small")?, NetConfig::small());
        assert_eq!(
            parse_net_config("official-small")?,
            NetConfig::official_small()
        );
        let cfg = parse_net_config(r#"{"n_cells": 500, "tnet": false}"#)?;
        assert_eq!((cfg.n_cells, cfg.tnet, cfg.d_model), (500, false, 256));
        assert!(parse_net_config("no-such-preset").is_err());
        assert!(parse_net_config(r#"{"heads": 3}"#).is_err());
        Ok(())
    }

    #[test]
    fn weights_config_is_the_config_open_weights_builds() -> Result<(), Box<dyn std::error::Error>>
    {
        let dir = tempfile::tempdir()?;
        let own = dir.path().join("tiny.safetensors");
        NdtTransformer::new(tiny(), &Device::Cpu)?.save(&own)?;
        assert_eq!(weights_config(&own, None)?, tiny());
        assert_eq!(open_weights(&own, None, &Device::Cpu)?.config(), &tiny());
        let given = NetConfig::small();
        assert_eq!(weights_config(&own, Some(given.clone()))?, given);
        // No config in the file (an official checkpoint): the paper's network, 2000 cells.
        let official = dir.path().join("model.pth.tar");
        std::fs::write(&official, b"PK not a safetensors file")?;
        assert_eq!(weights_config(&official, None)?.n_cells, 2000);
        assert!(weights_config(dir.path().join("missing"), None).is_err());
        Ok(())
    }
}
