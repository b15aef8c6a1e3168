//! The run config file (CONFIG.toml): an `ndt_net::train::TrainConfig` (every key optional,
//! defaults = the paper) plus an optional `[net]` table: `preset = "small" | "paper" |
//! "official_small"` (default "small") and any `ndt_net::NetConfig` field to override.
//!
//! Every error is one line naming the file, and the line and column of the offending key or value
//! when TOML has one (`CONFIG.toml:3:1: unknown field ...`).

use std::ops::Range;
use std::path::Path;

use anyhow::{Context, anyhow};
use ndt_net::NetConfig;
use ndt_net::train::TrainConfig;
use serde::Deserialize;
use toml::de::{DeTable, DeValue, ValueDeserializer};

/// Reads CONFIG.toml: the training config and the network config of its `[net]` table.
pub fn read_run_config(path: &Path) -> anyhow::Result<(TrainConfig, NetConfig)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_run_config(&text, path)
}

/// Parses the text of CONFIG.toml (`path` only names it in errors).
pub fn parse_run_config(text: &str, path: &Path) -> anyhow::Result<(TrainConfig, NetConfig)> {
    let located = |e: toml::de::Error| anyhow!("{}", at(path, text, e.span(), e.message()));
    let mut root = DeTable::parse(text).map_err(located)?;
    let net = root.get_mut().remove("net");
    let config = TrainConfig::deserialize(toml::de::Deserializer::from(root)).map_err(located)?;
    config.validate(path)?;
    let net = net_config(net, text, path)?;
    Ok((config, net))
}

/// `path:line:column: message` for a byte span of `text`, `path: message` without one.
fn at(path: &Path, text: &str, span: Option<Range<usize>>, message: &str) -> String {
    let message = message.trim().replace('\n', " ");
    match span {
        Some(span) if span.start <= text.len() => {
            let before = &text[..span.start];
            let line = before.matches('\n').count() + 1;
            let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!("{}:{line}:{column}: {message}", path.display())
        }
        _ => format!("{}: {message}", path.display()),
    }
}

/// The network config of a `[net]` table: a preset and field overrides (each checked as it is
/// applied, so an error points at its key or value).
fn net_config(
    value: Option<toml::Spanned<DeValue<'_>>>,
    text: &str,
    path: &Path,
) -> anyhow::Result<NetConfig> {
    let fail = |span: Range<usize>, message: String| {
        anyhow!(
            "{}",
            at(path, text, Some(span), &format!("[net] {message}"))
        )
    };
    let Some(value) = value else {
        return Ok(NetConfig::small());
    };
    let span = value.span();
    let DeValue::Table(overrides) = value.into_inner() else {
        return Err(fail(span, "must be a table".into()));
    };
    let mut overrides: Vec<_> = overrides.into_iter().collect();
    let (preset, preset_span) = match overrides.iter().position(|(k, _)| k.get_ref() == "preset") {
        None => ("small".to_string(), span.clone()),
        Some(i) => {
            let (_, v) = overrides.remove(i);
            match v.get_ref().as_str() {
                Some(s) => (s.to_string(), v.span()),
                None => return Err(fail(v.span(), "preset must be a string".into())),
            }
        }
    };
    let mut table = toml::Table::try_from(match preset.as_str() {
        "small" => NetConfig::small(),
        "paper" => NetConfig::paper(),
        "official_small" => NetConfig::official_small(),
        other => {
            return Err(fail(
                preset_span,
                format!("unknown preset {other:?} (small, paper, official_small)"),
            ));
        }
    })?;
    for (key, v) in overrides {
        let name = key.get_ref().to_string();
        if !table.contains_key(&name) {
            return Err(fail(
                key.span(),
                format!("unknown network setting {name:?}"),
            ));
        }
        let value_span = v.span();
        let v = toml::Value::deserialize(ValueDeserializer::from(v))
            .map_err(|e| fail(value_span.clone(), format!("{name}: {}", e.message())))?;
        table.insert(name.clone(), v);
        NetConfig::deserialize(toml::Value::Table(table.clone()))
            .map_err(|e| fail(value_span, format!("{name}: {}", e.message())))?;
    }
    let cfg = NetConfig::deserialize(toml::Value::Table(table))
        .map_err(|e| fail(span.clone(), e.message().to_string()))?;
    cfg.validate().map_err(|e| fail(span, e.to_string()))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<(TrainConfig, NetConfig)> {
        parse_run_config(text, Path::new("run.toml"))
    }

    fn error(text: &str) -> String {
        match parse(text) {
            Ok(c) => panic!("{text:?} parsed: {c:?}"),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn net_table_selects_a_preset_and_overrides_fields() -> anyhow::Result<()> {
        let (train, net) = parse("epochs = 3\n[net]\npreset = \"paper\"\ndropout = 0.0\n")?;
        assert_eq!(train.epochs, 3);
        assert_eq!(
            net,
            NetConfig {
                dropout: 0.0,
                ..NetConfig::paper()
            }
        );
        let (train, net) = parse("")?;
        assert_eq!(train, TrainConfig::default());
        assert_eq!(net, NetConfig::small());
        Ok(())
    }

    #[test]
    fn errors_are_one_line_with_the_file_line_and_key() {
        let cases = [
            ("epochs = 3\nepochz = 4\n", "run.toml:2:1:", "epochz"),
            (
                "[optimizer]\nlr = \"fast\"\n",
                "run.toml:2:6:",
                "invalid type",
            ),
            ("epochs = [\n", "run.toml:1:11:", "unclosed array"),
            ("[net]\ndropuot = 0.0\n", "run.toml:2:1:", "dropuot"),
            ("[net]\nlayers = \"two\"\n", "run.toml:2:10:", "layers"),
            ("[net]\npreset = \"huge\"\n", "run.toml:2:10:", "huge"),
            ("net = 3\n", "run.toml:1:7:", "table"),
            ("[net]\nd_model = 0\n", "run.toml:1:", "d_model must be > 0"),
        ];
        for (text, prefix, needle) in cases {
            let e = error(text);
            assert!(e.starts_with(prefix), "{text:?}: {e}");
            assert!(e.contains(needle), "{text:?}: {e}");
            assert!(!e.contains('\n'), "{text:?}: {e}");
        }
    }
}
