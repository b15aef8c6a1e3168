//! A weight file's config cannot make the loader allocate more than the file could hold:
//! [`NetConfig::min_parameters`] is a true lower bound of the parameters a network has (checked
//! against the built networks' state dicts), and tight enough to bound what `new` allocates;
//! a file whose config needs more than it holds is refused before any network is built.

use candle_core::Device;
use ndt_net::{InputMode, NdtTransformer, NetConfig};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn parameters(cfg: &NetConfig) -> Result<u128> {
    let net = NdtTransformer::new(cfg.clone(), &Device::Cpu)?;
    Ok(net
        .state_dict()?
        .iter()
        .map(|(_, t)| t.elem_count() as u128)
        .sum())
}

#[test]
fn min_parameters_bounds_the_state_dict() -> Result<()> {
    let one_layer = NetConfig {
        layers: 1,
        ..NetConfig::official_small()
    };
    let configs = [
        NetConfig::paper(),
        NetConfig::small(),
        NetConfig::official_small(),
        NetConfig {
            tnet: false,
            input: InputMode::MeansOnly,
            ..one_layer.clone()
        },
        NetConfig {
            input: InputMode::CovOnly,
            tnet: false,
            ..one_layer
        },
    ];
    for cfg in configs {
        let (lower, actual) = (cfg.min_parameters(), parameters(&cfg)?);
        assert!(lower <= actual, "{cfg:?}: bound {lower} > {actual}");
        // Tight: at most twice the bound plus the T-Net's fixed 0.8 M and the linear terms.
        assert!(
            actual <= 2 * lower + 1_000_000,
            "{cfg:?}: {actual} vs bound {lower}"
        );
    }
    Ok(())
}

#[test]
fn a_config_larger_than_the_file_is_refused_before_building() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("small.safetensors");
    // The official-small tensors under a config in the metadata that needs 10 GB.
    let net = NdtTransformer::new(NetConfig::official_small(), &Device::Cpu)?;
    let huge = NetConfig {
        d_model: 1 << 14,
        heads: 1,
        feed_forward: 1 << 14,
        ..NetConfig::paper()
    };
    let meta = std::collections::HashMap::from([(
        ndt_net::CONFIG_METADATA_KEY.to_string(),
        serde_json::to_string(&huge)?,
    )]);
    let tensors = net.state_dict()?;
    let bytes = safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))?;
    std::fs::write(&path, bytes)?;
    let err = match NdtTransformer::load(&path, &Device::Cpu) {
        Ok(_) => panic!("a 10 GB network was built"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("small.safetensors"), "{err}");
    assert!(err.contains("more than the file's"), "{err}");
    Ok(())
}
