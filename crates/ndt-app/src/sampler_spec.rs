//! `--sampler` values: a [`SamplerConfig`] given on the command line as a preset name, inline
//! JSON or a JSON file, the three forms `--net-config` accepts for the network.

use std::path::Path;

use anyhow::{Context, Result, bail};
use ndt_sample::SamplerConfig;

/// Parses a `--sampler` value:
///
/// - `paper` or `pointnetvlad`: [`SamplerConfig::paper`] / [`SamplerConfig::pointnetvlad`];
/// - text starting with `{`: inline JSON, e.g. `{"n_cells":1000,"radius":0.1}`;
/// - anything else: the path of a JSON file.
///
/// JSON holds fields of [`SamplerConfig`]; missing fields take the paper defaults and unknown
/// fields are refused. The result is validated. Errors name the value or the file.
///
/// ```
/// let cfg = ndt_app::parse_sampler_config(r#"{"n_cells": 1000, "radius": 0.1}"#)?;
/// assert_eq!((cfg.n_cells, cfg.radius), (1000, 0.1));
/// # Ok::<(), anyhow::Error>(())
/// ```
pub fn parse_sampler_config(spec: &str) -> Result<SamplerConfig> {
    let config = match spec.trim() {
        "paper" => SamplerConfig::paper(),
        "pointnetvlad" => SamplerConfig::pointnetvlad(),
        inline if inline.starts_with('{') => serde_json::from_str(inline)
            .with_context(|| format!("--sampler {spec:?}: not a sampler config JSON"))?,
        _ => {
            let path = Path::new(spec);
            if !path.is_file() {
                bail!(
                    "--sampler {spec:?}: neither a preset (paper, pointnetvlad), inline JSON \
                     ({{\"n_cells\": ...}}) nor an existing JSON file"
                );
            }
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read the sampler config", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a sampler config JSON", path.display()))?
        }
    };
    config
        .validate()
        .with_context(|| format!("--sampler {spec:?}"))?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::parse_sampler_config;
    use ndt_sample::SamplerConfig;

    #[test]
    fn presets_inline_json_and_files_give_the_same_configs() -> anyhow::Result<()> {
        assert_eq!(parse_sampler_config("paper")?, SamplerConfig::paper());
        assert_eq!(
            parse_sampler_config("pointnetvlad")?,
            SamplerConfig::pointnetvlad()
        );
        // The value of data/models/README.md: missing fields are the paper's.
        let inline = parse_sampler_config(r#" {"n_cells":1000,"radius":0.1}"#)?;
        let expected = SamplerConfig {
            n_cells: 1000,
            radius: 0.1,
            ..SamplerConfig::paper()
        };
        assert_eq!(inline, expected);
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("sampler.json");
        std::fs::write(&path, r#"{"n_cells":1000,"radius":0.1}"#)?;
        let path = path.to_str().expect("utf-8 temp path");
        assert_eq!(parse_sampler_config(path)?, expected);
        // Configs written before the field lost its `_m` (cloud units, not metres) still read.
        let old = parse_sampler_config(r#"{"n_cells":1000,"radius_m":0.1}"#)?;
        assert_eq!(old, expected);
        Ok(())
    }

    #[test]
    fn bad_values_are_one_error_naming_the_problem() {
        let message = |spec: &str| match parse_sampler_config(spec) {
            Ok(cfg) => panic!("{spec:?} parsed as {cfg:?}"),
            Err(err) => format!("{err:#}"),
        };
        let m = message("no/such/file.json");
        assert!(
            m.contains("no/such/file.json") && m.contains("preset"),
            "{m}"
        );
        let m = message(r#"{"n_cell": 1000}"#);
        assert!(
            m.contains("n_cell") && m.contains("not a sampler config"),
            "{m}"
        );
        let m = message(r#"{"radius": -1}"#);
        assert!(m.contains("radius"), "{m}");
    }
}
