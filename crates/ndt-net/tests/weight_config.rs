//! Weight files without (or with broken) config metadata: never a silent fall back to the paper
//! config that then fails on dozens of mis-shaped tensors; the error names the file, the config
//! tried and says to pass `--net-config`. Declared safetensors header sizes are checked against
//! the file before anything is allocated.

use candle_core::Device;
use ndt_net::{NdtTransformer, NetConfig, NetError, open_weights, read_config, weights_config};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn tiny() -> NetConfig {
    NetConfig {
        n_cells: 16,
        d_model: 16,
        heads: 2,
        feed_forward: 32,
        layers: 1,
        emb_dims: 24,
        clusters: 4,
        output_dim: 8,
        seed: 7,
        ..NetConfig::paper()
    }
}

/// `bytes` of a safetensors file with its `__metadata__` replaced by `metadata` (JSON, or none).
fn with_metadata(bytes: &[u8], metadata: Option<serde_json::Value>) -> Result<Vec<u8>> {
    let n = u64::from_le_bytes(bytes[..8].try_into()?) as usize;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n])?;
    header.remove("__metadata__");
    if let Some(m) = metadata {
        header.insert("__metadata__".into(), m);
    }
    let mut text = serde_json::to_vec(&header)?;
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

#[test]
fn weights_without_config_metadata_say_which_config_was_tried_and_to_pass_one() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let saved = dir.path().join("tiny.safetensors");
    NdtTransformer::new(tiny(), &Device::Cpu)?.save(&saved)?;
    let bytes = std::fs::read(&saved)?;

    let bare = dir.path().join("bare.safetensors");
    std::fs::write(&bare, with_metadata(&bytes, None)?)?;
    let err = open_weights(&bare, None, &Device::Cpu).expect_err("paper config does not fit");
    assert!(matches!(err, NetError::NoStoredConfig { .. }), "{err:?}");
    let msg = err.to_string();
    for needle in [
        "bare.safetensors: the file stores no network config",
        "the paper config",
        "--net-config",
        "mis-shaped",
    ] {
        assert!(msg.contains(needle), "{needle:?} not in {msg}");
    }
    // With the config given, the same file loads.
    let net = open_weights(&bare, Some(tiny()), &Device::Cpu)?;
    assert_eq!(net.config().n_cells, 16);

    // Broken metadata is an error, not the paper config.
    let broken = dir.path().join("broken.safetensors");
    let meta = serde_json::json!({ "ndt_net_config": "{not json" });
    std::fs::write(&broken, with_metadata(&bytes, Some(meta))?)?;
    for err in [
        open_weights(&broken, None, &Device::Cpu)
            .map(|_| ())
            .expect_err("broken metadata"),
        weights_config(&broken, None)
            .map(|_| ())
            .expect_err("broken metadata"),
    ] {
        let msg = err.to_string();
        assert!(
            msg.contains("broken.safetensors: bad `ndt_net_config` metadata")
                && msg.contains("--net-config"),
            "{msg}"
        );
    }
    assert!(open_weights(&broken, Some(tiny()), &Device::Cpu).is_ok());
    Ok(())
}

#[test]
fn a_safetensors_header_longer_than_the_file_is_refused_before_allocating() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("short.safetensors");
    let mut bytes = 99_999_999u64.to_le_bytes().to_vec();
    bytes.extend_from_slice(b"{}");
    std::fs::write(&path, &bytes)?;
    let msg = read_config(&path).expect_err("truncated").to_string();
    assert!(
        msg.contains("short.safetensors: truncated safetensors file: the header declares 99999999 bytes, the file holds 2"),
        "{msg}"
    );
    Ok(())
}
