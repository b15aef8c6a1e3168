//! Weight files: full-size official layout, safetensors round trip, mismatch and format errors.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use ndt_net::{MisShaped, NdtTransformer, NetConfig, NetError};
use ndt_testkit::{Lcg, golden};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// A tiny config (fast tests) that still has every kind of tensor.
fn tiny() -> NetConfig {
    NetConfig {
        n_cells: 16,
        d_model: 16,
        heads: 2,
        feed_forward: 32,
        layers: 2,
        emb_dims: 24,
        clusters: 4,
        output_dim: 8,
        seed: 7,
        ..NetConfig::paper()
    }
}

fn random_cells(batch: usize, n: usize, seed: u64) -> Vec<f32> {
    // Means in [-1, 1], covariances ~1e-3 (unscaled, as the data gives them).
    let mut r = Lcg::new(seed);
    (0..batch * n * 12)
        .map(|i| {
            if i % 12 < 3 {
                r.signed_f32()
            } else {
                1e-3 * r.signed_f32()
            }
        })
        .collect()
}

/// The official full-size names and shapes (`official_full_state_dict_shapes.txt`).
fn official_full_shapes() -> Result<Vec<(String, Vec<usize>, String)>> {
    let text = std::fs::read_to_string(golden::official_full_state_dict_shapes())?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let cols: Vec<&str> = line.split('\t').collect();
        if cols.len() != 3 {
            return Err(format!("line {}: expected 3 tab-separated columns", i + 1).into());
        }
        let dims = cols[1].trim_matches(|c| c == '[' || c == ']');
        let shape = dims
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::parse)
            .collect::<std::result::Result<Vec<usize>, _>>()?;
        out.push((cols[0].to_string(), shape, cols[2].to_string()));
    }
    Ok(out)
}

#[test]
fn paper_preset_has_the_official_full_layout() -> Result<()> {
    let shapes = official_full_shapes()?;
    assert_eq!(shapes.len(), 79);
    let net = NdtTransformer::new(NetConfig::paper(), &Device::Cpu)?;
    let expected = net.expected_shapes();
    let official: std::collections::BTreeMap<String, Vec<usize>> = shapes
        .iter()
        .filter(|(n, _, _)| !n.ends_with("num_batches_tracked"))
        .map(|(n, s, _)| (n.clone(), s.clone()))
        .collect();
    assert_eq!(expected, official);
    // About 20.7 M parameters, 82% of them the NetVLAD output projection.
    let n = net.num_trainable();
    assert!((20_600_000..20_800_000).contains(&n), "{n} parameters");
    let vlad = net.named_tensors()["net_vlad.hidden1_weights"].elem_count();
    assert!((0.80..0.83).contains(&(vlad as f64 / n as f64)));
    // The documented size of the `small` preset (about 2.1 M).
    let small = NdtTransformer::new(NetConfig::small(), &Device::Cpu)?.num_trainable();
    assert!(
        (2_000_000..2_200_000).contains(&small),
        "{small} parameters"
    );
    Ok(())
}

#[test]
fn full_size_official_checkpoint_loads() -> Result<()> {
    // A random checkpoint with every official name and shape (num_batches_tracked as i64
    // scalars, a DataParallel `module.` prefix), written as safetensors.
    let dev = Device::Cpu;
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for (name, shape, dtype) in official_full_shapes()? {
        let t = if dtype == "int64" {
            Tensor::new(&[7i64], &dev)?.reshape(())?
        } else {
            let t = Tensor::randn(0f32, 0.02, shape.as_slice(), &dev)?;
            if name.ends_with("running_var") {
                (t.abs()? + 0.5)?
            } else {
                t
            }
        };
        tensors.insert(format!("module.{name}"), t);
    }
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("official_full.safetensors");
    candle_core::safetensors::save(&tensors, &path)?;
    let net = NdtTransformer::from_official(&path, NetConfig::paper(), &dev)?;
    for (name, var) in net.named_tensors() {
        let want = &tensors[&format!("module.{name}")];
        let diff = (var.as_tensor() - want)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert_eq!(diff, 0.0, "{name}");
    }
    // And it runs: one descriptor of the right length, finite, and the paper-size packed
    // path (frozen, every level this CPU runs) equals the candle composition.
    let cells = ndt_net::CellBatch::from_rows(random_cells(1, 2000, 1), 2000)?;
    let d = net.describe(&cells)?;
    assert_eq!(d.len(), 256);
    assert!(d.iter().all(|v| v.is_finite()));
    let mut reference = NdtTransformer::from_official(&path, NetConfig::paper(), &dev)?;
    reference.set_attention_impl(ndt_net::AttentionImpl::Reference);
    let want = reference.describe(&cells)?;
    let scale = want.iter().fold(0f32, |a, b| a.max(b.abs()));
    for level in ndt_cpu::runnable() {
        let got = ndt_net::FrozenNet::with_level(&net, level)?.describe(&cells)?;
        let err = got
            .iter()
            .zip(&want)
            .fold(0f32, |a, (g, w)| a.max((g - w).abs()))
            / scale;
        eprintln!("paper size, {level}: relative error {err:.2e} vs the candle composition");
        assert!(err < 1e-5, "{level}: {err:e}");
    }
    Ok(())
}

/// A [`tiny`] network with non-trivial running statistics (and BatchNorm counters):
/// `forwards` train-mode forwards of 3 clouds of [`random_cells`] with `seed`, which it returns.
fn trained_tiny(forwards: usize, seed: u64) -> Result<(NdtTransformer, Vec<f32>)> {
    let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
    let cells = random_cells(3, 16, seed);
    let x = Tensor::from_slice(&cells, (3, 16, 12), &Device::Cpu)?;
    for _ in 0..forwards {
        net.forward_t(&x, true)?;
    }
    Ok((net, cells))
}

#[test]
fn safetensors_round_trip() -> Result<()> {
    let dev = Device::Cpu;
    let (net, cells) = trained_tiny(1, 2)?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("net.safetensors");
    net.save(&path)?;
    // Nothing but the file itself is left in the directory (atomic write cleaned up).
    let entries: Vec<_> = std::fs::read_dir(dir.path())?.collect();
    assert_eq!(entries.len(), 1);
    assert_eq!(ndt_net::read_config(&path)?, tiny());
    let back = NdtTransformer::load(&path, &dev)?;
    assert_eq!(back.config(), net.config());
    assert_eq!(back.named_tensors().len(), net.named_tensors().len());
    for (name, var) in net.named_tensors() {
        let other = back.named_tensors()[name].as_tensor();
        let diff = (var.as_tensor() - other)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert_eq!(diff, 0.0, "{name}");
    }
    let cells = ndt_net::CellBatch::from_rows(cells, 16)?;
    assert_eq!(net.describe(&cells)?, back.describe(&cells)?);
    Ok(())
}

#[test]
fn mismatched_weights_are_listed_by_name() -> Result<()> {
    let dev = Device::Cpu;
    let net = NdtTransformer::new(tiny(), &dev)?;
    let mut tensors: HashMap<String, Tensor> = net
        .named_tensors()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_detached_tensor()))
        .collect();
    tensors.remove("net_vlad.bn2.running_var");
    tensors.insert("extra.weight".into(), Tensor::zeros(3, DType::F32, &dev)?);
    tensors.insert(
        "Transformer.conv1.weight".into(),
        Tensor::zeros((16, 12), DType::F32, &dev)?,
    );
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bad.safetensors");
    candle_core::safetensors::save(&tensors, &path)?;
    let before = net.named_tensors()["net_vlad.cluster_weights"]
        .as_tensor()
        .to_vec2::<f32>()?;
    match net.import_weights(&path) {
        Err(
            ref e @ NetError::WeightMismatch {
                ref path,
                ref missing,
                ref unexpected,
                ref mis_shaped,
            },
        ) => {
            assert!(path.ends_with("bad.safetensors"));
            assert_eq!(missing, &["net_vlad.bn2.running_var".to_string()]);
            assert_eq!(unexpected, &["extra.weight".to_string()]);
            assert_eq!(
                mis_shaped,
                &[MisShaped {
                    name: "Transformer.conv1.weight".into(),
                    expected: vec![16, 12, 1, 1],
                    found: vec![16, 12],
                }]
            );
            let msg = e.to_string();
            for s in [
                "bad.safetensors",
                "missing: net_vlad.bn2.running_var",
                "unexpected: extra.weight",
                "mis-shaped: Transformer.conv1.weight",
            ] {
                assert!(msg.contains(s), "{msg}");
            }
        }
        other => return Err(format!("expected WeightMismatch, got {other:?}").into()),
    }
    // Nothing was changed.
    let after = net.named_tensors()["net_vlad.cluster_weights"]
        .as_tensor()
        .to_vec2::<f32>()?;
    assert_eq!(before, after);
    // The official small checkpoint does not fit the paper sizes: mis-shaped tensors.
    let paper = NdtTransformer::new(NetConfig::paper(), &dev)?;
    match paper.import_weights(golden::official_small_checkpoint()) {
        Err(NetError::WeightMismatch { mis_shaped, .. }) => assert!(!mis_shaped.is_empty()),
        other => return Err(format!("expected WeightMismatch, got {other:?}").into()),
    }
    // `from_official` knows so from the file's size (9.96 MB for a network of at least 19.3M
    // parameters) before it builds the paper network.
    match NdtTransformer::from_official(
        golden::official_small_checkpoint(),
        NetConfig::paper(),
        &dev,
    ) {
        Err(NetError::TooSmallForConfig {
            min_parameters,
            bytes,
            ..
        }) => assert!(min_parameters * 2 > u128::from(bytes)),
        other => return Err(format!("expected TooSmallForConfig, got {other:?}").into()),
    }
    Ok(())
}

#[test]
fn legacy_and_unknown_files_give_clear_errors() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let legacy = dir.path().join("legacy.pth.tar");
    // A legacy torch.save stream starts with a pickled magic number (protocol 2).
    std::fs::write(
        &legacy,
        [0x80u8, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9],
    )?;
    let net = NdtTransformer::new(tiny(), &Device::Cpu)?;
    let e = net
        .import_weights(&legacy)
        .err()
        .ok_or("legacy file accepted")?;
    assert!(matches!(e, NetError::LegacyTorchFormat { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("legacy.pth.tar") && msg.contains("re-save"),
        "{msg}"
    );

    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, b"hello world, not weights")?;
    let e = net.import_weights(&junk).err().ok_or("junk accepted")?;
    assert!(e.to_string().contains("junk.bin"), "{e}");

    let missing = dir.path().join("missing.safetensors");
    let e = net.import_weights(&missing).err().ok_or("missing file")?;
    assert!(matches!(e, NetError::Io { .. }) && e.to_string().contains("missing.safetensors"));

    // A safetensors file without our metadata cannot be `load`ed (no config).
    let plain = dir.path().join("plain.safetensors");
    let t: HashMap<String, Tensor> =
        HashMap::from([("a".into(), Tensor::zeros(2, DType::F32, &Device::Cpu)?)]);
    candle_core::safetensors::save(&t, &plain)?;
    let e = NdtTransformer::load(&plain, &Device::Cpu)
        .err()
        .ok_or("no-metadata file loaded")?;
    assert!(e.to_string().contains("ndt_net_config"), "{e}");
    Ok(())
}

/// `(name, shape, dtype)` of every tensor of a `.pth.tar` state dict, in the file's order.
fn pth_layout(path: &std::path::Path) -> Result<Vec<(String, Vec<usize>, String)>> {
    let infos = candle_core::pickle::read_pth_tensor_info(path, false, Some("state_dict"))?;
    Ok(infos
        .into_iter()
        .map(|i| {
            let dtype = match i.dtype {
                DType::F32 => "float32",
                DType::I64 => "int64",
                _ => "other",
            };
            (i.name, i.layout.dims().to_vec(), dtype.to_string())
        })
        .collect())
}

#[test]
fn pth_export_has_the_official_full_state_dict() -> Result<()> {
    // The paper preset exported: exactly the keys, shapes and dtypes PyTorch's `state_dict()`
    // of the official model lists (the golden file made by the official code).
    let net = NdtTransformer::new(NetConfig::paper(), &Device::Cpu)?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("paper.pth.tar");
    net.export_pth(&path)?;
    // Compared sorted: candle's reader lists a dict's items in reverse (`SETITEMS` popped from
    // the end); the order in the file is PyTorch's, checked with torch by
    // `benches/pth_export_check.py`.
    let mut got = pth_layout(&path)?;
    let mut want = official_full_shapes()?;
    got.sort();
    want.sort();
    assert_eq!(got, want);
    // Only the file itself is left (atomic write).
    assert_eq!(std::fs::read_dir(dir.path())?.count(), 1);
    Ok(())
}

#[test]
fn pth_export_reads_back_bit_identical() -> Result<()> {
    let dev = Device::Cpu;
    let (net, cells) = trained_tiny(2, 5)?;
    assert!(net.num_batches_tracked().values().all(|&n| n == 2));
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("tiny.pth.tar");
    net.export_pth(&path)?;
    // Read with candle's reader directly: every tensor, bit for bit, counters included.
    let back: HashMap<String, Tensor> =
        candle_core::pickle::read_all_with_key(&path, Some("state_dict"))?
            .into_iter()
            .collect();
    let want = net.state_dict()?;
    assert_eq!(back.len(), want.len());
    for (name, t) in &want {
        let got = &back[name];
        assert_eq!(got.dims(), t.dims(), "{name}");
        assert_eq!(got.dtype(), t.dtype(), "{name}");
        if t.dtype() == DType::I64 {
            assert_eq!(got.to_vec0::<i64>()?, 2, "{name}");
        } else {
            let (a, b) = (
                got.flatten_all()?.to_vec1::<f32>()?,
                t.flatten_all()?.to_vec1::<f32>()?,
            );
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{name}"
            );
        }
    }
    // And through the model's own import: the same descriptors and counters.
    let imported = NdtTransformer::new(tiny(), &dev)?;
    imported.import_weights(&path)?;
    assert_eq!(imported.num_batches_tracked(), net.num_batches_tracked());
    let cells = ndt_net::CellBatch::from_rows(cells, net.config().n_cells)?;
    assert_eq!(imported.describe(&cells)?, net.describe(&cells)?);
    Ok(())
}

#[test]
fn batch_norm_counters_round_trip_through_safetensors() -> Result<()> {
    let dev = Device::Cpu;
    let net = NdtTransformer::new(tiny(), &dev)?;
    let names: Vec<String> = net.num_batches_tracked().into_keys().collect();
    // One per BatchNorm of the official model (bn1, bn2, the two NetVLAD ones, the gating one).
    assert_eq!(
        names,
        [
            "Transformer.bn1.num_batches_tracked",
            "Transformer.bn2.num_batches_tracked",
            "net_vlad.bn1.num_batches_tracked",
            "net_vlad.bn2.num_batches_tracked",
            "net_vlad.context_gating.bn1.num_batches_tracked",
        ]
    );
    assert!(net.num_batches_tracked().values().all(|&n| n == 0));
    let x = Tensor::from_slice(&random_cells(2, 16, 3), (2, 16, 12), &dev)?;
    net.forward_t(&x, true)?;
    net.forward_t(&x, false)?; // eval forwards do not count
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("net.safetensors");
    net.save(&path)?;
    let raw = candle_core::safetensors::load(&path, &dev)?;
    for name in &names {
        assert_eq!(raw[name].dtype(), DType::I64);
        assert_eq!(raw[name].dims(), &[] as &[usize]);
        assert_eq!(raw[name].to_vec0::<i64>()?, 1, "{name}");
    }
    assert_eq!(
        NdtTransformer::load(&path, &dev)?.num_batches_tracked(),
        net.num_batches_tracked()
    );
    // A file without counters (written before they were saved) imports them as 0.
    let old: HashMap<String, Tensor> = raw
        .into_iter()
        .filter(|(k, _)| !k.ends_with("num_batches_tracked"))
        .collect();
    let old_path = dir.path().join("old.safetensors");
    candle_core::safetensors::save(&old, &old_path)?;
    net.import_weights(&old_path)?;
    assert!(net.num_batches_tracked().values().all(|&n| n == 0));
    Ok(())
}

/// A training checkpoint carries the BatchNorm `num_batches_tracked` counters, so a resumed run
/// writes the same counters into its final weights as an uninterrupted one.
#[test]
fn checkpoints_keep_the_batch_norm_counters() -> std::result::Result<(), Box<dyn std::error::Error>>
{
    use ndt_net::train::{
        Optimizer, OptimizerConfig, TrainState, TrainableModel, load_checkpoint, save_checkpoint,
    };
    let (net, _) = trained_tiny(3, 7)?;
    let counters = net.num_batches_tracked();
    // One counter per BatchNorm (each has a running mean).
    let batch_norms = net
        .named_tensors()
        .keys()
        .filter(|k| k.ends_with(".running_mean"))
        .count();
    assert!(batch_norms > 0);
    assert_eq!(counters.len(), batch_norms);
    assert!(counters.values().all(|&n| n == 3), "{counters:?}");
    let optimizer = Optimizer::new(net.trainable_vars(), &OptimizerConfig::default(), true)?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("latest.safetensors");
    save_checkpoint(&path, &net, &optimizer, &TrainState::fresh(1, 1e-5), None)?;

    // A fresh process: its counters start at 0 and come back from the checkpoint.
    let fresh = NdtTransformer::new(tiny(), &Device::Cpu)?;
    assert!(fresh.num_batches_tracked().values().all(|&n| n == 0));
    let mut opt = Optimizer::new(fresh.trainable_vars(), &OptimizerConfig::default(), true)?;
    load_checkpoint(&path, &fresh, &mut opt)?;
    assert_eq!(fresh.num_batches_tracked(), counters);
    // And the final weights it writes hold them.
    let weights = dir.path().join("weights.safetensors");
    fresh.save(&weights)?;
    let back = NdtTransformer::load(&weights, &Device::Cpu)?;
    assert_eq!(back.num_batches_tracked(), counters);
    // A counter the model does not have is refused, naming it.
    let mut unknown = counters.clone();
    unknown.insert("Transformer.bn9.num_batches_tracked".into(), 1);
    let err = fresh.set_num_batches_tracked(&unknown).unwrap_err();
    assert!(err.to_string().contains("bn9"), "{err}");
    Ok(())
}

// Weight files without (or with broken) config metadata: never a silent fall back to the paper
// config that then fails on dozens of mis-shaped tensors; the error names the file, the config
// tried and says to pass `--net-config`. Declared safetensors header sizes are checked against
// the file before anything is allocated.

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
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

#[test]
fn weights_without_config_large_enough_for_the_paper_network_list_the_mismatch() -> Result<()> {
    // A file as large as the paper network's smallest encoding, whose one tensor is not one of
    // the network's: the paper network is built and every tensor is checked by name.
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("other.safetensors");
    let elems = usize::try_from(NetConfig::paper().min_parameters())?;
    let other = Tensor::zeros(elems, DType::F16, &Device::Cpu)?;
    safetensors::serialize_to_file([("other.weight", &other)], None, &path)?;
    let err = ndt_net::open_weights(&path, None, &Device::Cpu).expect_err("not the paper network");
    assert!(matches!(err, NetError::NoStoredConfig { .. }), "{err:?}");
    let msg = err.to_string();
    for needle in [
        "other.safetensors: the file stores no network config",
        "--net-config",
        "unexpected: other.weight",
        "missing: ",
    ] {
        assert!(msg.contains(needle), "{needle:?} not in {msg}");
    }
    Ok(())
}

#[test]
fn weights_without_config_metadata_say_which_config_was_tried_and_to_pass_one() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let saved = dir.path().join("tiny.safetensors");
    NdtTransformer::new(tiny(), &Device::Cpu)?.save(&saved)?;
    let bytes = std::fs::read(&saved)?;

    let bare = dir.path().join("bare.safetensors");
    std::fs::write(&bare, with_metadata(&bytes, None)?)?;
    let err =
        ndt_net::open_weights(&bare, None, &Device::Cpu).expect_err("paper config does not fit");
    assert!(matches!(err, NetError::NoStoredConfig { .. }), "{err:?}");
    let msg = err.to_string();
    for needle in [
        "bare.safetensors: the file stores no network config",
        "the paper config",
        "--net-config",
        // Far too small for the paper network: refused before that network is built.
        "the weights do not match the network config (d_model 256",
        "more than the file's",
    ] {
        assert!(msg.contains(needle), "{needle:?} not in {msg}");
    }
    // The config-less fallback is the only place the size check meets a user who gave no
    // config; with the paper config given, the same small file is refused the same way.
    let err = NdtTransformer::from_official(&bare, NetConfig::paper(), &Device::Cpu)
        .expect_err("too small for the paper network");
    assert!(matches!(err, NetError::TooSmallForConfig { .. }), "{err:?}");
    // With the config given, the same file loads.
    let net = ndt_net::open_weights(&bare, Some(tiny()), &Device::Cpu)?;
    assert_eq!(net.config(), &tiny());

    // Broken metadata is an error, not the paper config.
    let broken = dir.path().join("broken.safetensors");
    let meta = serde_json::json!({ "ndt_net_config": "{not json" });
    std::fs::write(&broken, with_metadata(&bytes, Some(meta))?)?;
    for err in [
        ndt_net::open_weights(&broken, None, &Device::Cpu)
            .map(|_| ())
            .expect_err("broken metadata"),
        ndt_net::weights_config(&broken, None)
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
    assert!(ndt_net::open_weights(&broken, Some(tiny()), &Device::Cpu).is_ok());
    Ok(())
}

#[test]
fn a_safetensors_header_longer_than_the_file_is_refused_before_allocating() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("short.safetensors");
    let mut bytes = 99_999_999u64.to_le_bytes().to_vec();
    bytes.extend_from_slice(b"{}");
    std::fs::write(&path, &bytes)?;
    let msg = ndt_net::read_config(&path)
        .expect_err("truncated")
        .to_string();
    assert!(
        msg.contains("short.safetensors: truncated safetensors file: the header declares 99999999 bytes, the file holds 2"),
        "{msg}"
    );
    Ok(())
}

/// Bit patterns of every tensor of `net`'s state dict, by name (counters as i64, the rest f32).
fn state_bits(net: &NdtTransformer) -> Result<Vec<(String, Vec<u64>)>> {
    let mut out = Vec::new();
    for (name, t) in net.state_dict()? {
        let bits = if t.dtype() == DType::I64 {
            t.flatten_all()?
                .to_vec1::<i64>()?
                .into_iter()
                .map(|v| v as u64)
                .collect()
        } else {
            t.flatten_all()?
                .to_vec1::<f32>()?
                .into_iter()
                .map(|v| u64::from(v.to_bits()))
                .collect()
        };
        out.push((name, bits));
    }
    Ok(out)
}

/// Opening a weight file starts from placeholder tensors, not the random initialisation: every
/// tensor of the opened network must be the file's (a tensor the import skipped would keep a
/// zero, or an initial value of seed 5 or 9), through `from_official` with a config of another
/// seed, `load` and `open_weights`.
#[test]
fn opened_networks_hold_the_files_tensors_whatever_the_seed() -> Result<()> {
    let dev = Device::Cpu;
    let dir = tempfile::tempdir()?;
    // A seed-5 network whose every float is its initial value + 0.25, so no tensor of the file
    // is an initial value or zero (the T-Net's fc3 and the BatchNorm shifts start at zero).
    let saved = NdtTransformer::new(NetConfig { seed: 5, ..tiny() }, &dev)?;
    let mut shifted = HashMap::new();
    for (name, t) in saved.state_dict()? {
        let t = if t.dtype() == DType::I64 {
            t
        } else {
            (t + 0.25)?
        };
        shifted.insert(name, t);
    }
    let plain = dir.path().join("shifted_plain.safetensors");
    candle_core::safetensors::save(&shifted, &plain)?;
    saved.import_weights(&plain)?;
    let path = dir.path().join("seed5.safetensors");
    saved.save(&path)?; // with the config metadata
    let want = state_bits(&saved)?;
    let init = state_bits(&NdtTransformer::new(NetConfig { seed: 5, ..tiny() }, &dev)?)?;
    for ((name, bits), (_, init_bits)) in want.iter().zip(&init) {
        if !name.ends_with("num_batches_tracked") {
            assert!(
                bits.iter().all(|&b| b != 0),
                "{name} has a zero in the file"
            );
            assert!(
                bits.iter().zip(init_bits).all(|(a, b)| a != b),
                "{name} has an initial value in the file"
            );
        }
    }
    let other_seed = NetConfig { seed: 9, ..tiny() };
    assert_ne!(
        state_bits(&NdtTransformer::new(other_seed.clone(), &dev)?)?,
        want,
        "seed 9 initialises differently"
    );
    let opened = [
        NdtTransformer::from_official(&path, other_seed.clone(), &dev)?,
        NdtTransformer::load(&path, &dev)?,
        ndt_net::open_weights(&path, None, &dev)?,
        ndt_net::open_weights(&path, Some(other_seed), &dev)?,
    ];
    for (i, net) in opened.iter().enumerate() {
        assert_eq!(state_bits(net)?, want, "opening #{i}");
    }
    Ok(())
}
