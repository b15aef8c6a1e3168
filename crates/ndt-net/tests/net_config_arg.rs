//! `--net-config` values (`ndt_net::parse_net_config`): presets, inline JSON and JSON files,
//! with every error naming where the config came from.

use ndt_net::{MAX_NET_CONFIG_FILE_BYTES, NetConfig, parse_net_config};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

#[test]
fn presets_inline_json_and_files_parse() -> Result<()> {
    assert_eq!(parse_net_config("small")?, NetConfig::small());
    let inline = parse_net_config(r#"{"d_model": 64, "heads": 4}"#)?;
    assert_eq!((inline.d_model, inline.heads), (64, 4));
    assert_eq!(inline.clusters, NetConfig::paper().clusters);
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("net.json");
    std::fs::write(&file, serde_json::to_string(&NetConfig::small())?)?;
    assert_eq!(
        parse_net_config(&file.to_string_lossy())?,
        NetConfig::small()
    );
    Ok(())
}

#[test]
fn an_invalid_config_file_is_named_in_the_error() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("odd_heads.json");
    std::fs::write(&file, r#"{"d_model": 256, "heads": 3}"#)?;
    let msg = parse_net_config(&file.to_string_lossy())
        .expect_err("256 is not divisible by 3")
        .to_string();
    assert!(msg.contains("odd_heads.json: "), "{msg}");
    assert!(
        msg.contains("d_model 256 is not divisible by heads 3"),
        "{msg}"
    );

    let msg = parse_net_config(r#"{"heads": 0}"#)
        .expect_err("zero heads")
        .to_string();
    assert!(
        msg.contains("inline --net-config JSON: heads must be > 0"),
        "{msg}"
    );

    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, "{\"d_model\": ")?;
    let msg = parse_net_config(&broken.to_string_lossy())
        .expect_err("truncated JSON")
        .to_string();
    assert!(msg.contains("broken.json: bad config JSON"), "{msg}");
    Ok(())
}

#[test]
fn a_huge_config_file_is_refused_without_reading_it() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("huge.json");
    // Sparse: its length says 1 GiB, nothing is written.
    std::fs::File::create(&file)?.set_len(1 << 30)?;
    let msg = parse_net_config(&file.to_string_lossy())
        .expect_err("1 GiB config")
        .to_string();
    assert!(
        msg.contains("huge.json: 1073741824 bytes is too large"),
        "{msg}"
    );
    assert!(
        msg.contains(&format!("at most {MAX_NET_CONFIG_FILE_BYTES} bytes")),
        "{msg}"
    );
    Ok(())
}
