//! Golden tests against the official PyTorch model: `official_small.pth.tar` and the tensors it
//! produced (`official_small_reference.safetensors`, see `/work/shared/docs/checkpoint.md`;
//! the shared copies of `shared/golden` in `ndt_testkit::golden`), and the `small` preset
//! against PyTorch (`tests/data/`).

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use ndt_net::{AttentionImpl, ForwardMode, FrozenNet, NdtTransformer, NetConfig};
use ndt_testkit::golden;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// A file of this crate's own `tests/data` (the `small` preset golden).
fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn reference() -> Result<HashMap<String, Tensor>> {
    Ok(candle_core::safetensors::load(
        golden::official_small_reference(),
        &Device::Cpu,
    )?)
}

/// The config of `official_small_config.json`, mapped onto [`NetConfig`].
fn official_small_config() -> Result<NetConfig> {
    let text = std::fs::read_to_string(golden::official_small_config())?;
    let j: serde_json::Value = serde_json::from_str(&text)?;
    let u =
        |k: &str| -> Result<usize> { Ok(j[k].as_u64().ok_or(format!("missing {k}"))? as usize) };
    Ok(NetConfig {
        n_cells: u("num_cells")?,
        emb_dims: u("emb_dims")?,
        layers: u("layers")?,
        clusters: u("clusters")?,
        output_dim: u("output_dim")?,
        d_model: u("d_model")?,
        heads: u("heads")?,
        feed_forward: u("ff")?,
        cov_scale: j["cov_scale"].as_f64().ok_or("missing cov_scale")? as f32,
        covariance_transform: j["covariance_transform"]
            .as_bool()
            .ok_or("missing covariance_transform")?,
        ..NetConfig::official_small()
    })
}

fn official_net() -> Result<NdtTransformer> {
    official_net_on(&Device::Cpu)
}

fn official_net_on(dev: &Device) -> Result<NdtTransformer> {
    Ok(NdtTransformer::from_official(
        golden::official_small_checkpoint(),
        official_small_config()?,
        dev,
    )?)
}

/// The official net with each attention kernel.
fn official_nets(dev: &Device) -> Result<Vec<NdtTransformer>> {
    [AttentionImpl::Fused, AttentionImpl::Reference]
        .into_iter()
        .map(|k| {
            let mut net = official_net_on(dev)?;
            net.set_attention_impl(k);
            Ok(net)
        })
        .collect()
}

/// max |a - b| / max |b|, after checking the shapes agree.
fn rel_err(a: &Tensor, b: &Tensor) -> Result<f32> {
    let a = a.to_device(&Device::Cpu)?;
    let b = b.to_device(&Device::Cpu)?;
    if a.dims() != b.dims() {
        return Err(format!("shape {:?} vs expected {:?}", a.dims(), b.dims()).into());
    }
    let diff = (&a - &b)?.abs()?.max_all()?.to_scalar::<f32>()?;
    let scale = b.abs()?.max_all()?.to_scalar::<f32>()?;
    Ok(diff / scale.max(f32::MIN_POSITIVE))
}

fn check(name: &str, got: &Tensor, expected: &Tensor, tol: f32) -> Result<()> {
    let e = rel_err(got, expected)?;
    eprintln!("{name}: relative error {e:.3e}");
    if e > tol {
        return Err(format!("{name}: relative error {e:.3e} > {tol:.0e}").into());
    }
    Ok(())
}

#[test]
fn official_small_config_matches_preset() -> Result<()> {
    assert_eq!(official_small_config()?, NetConfig::official_small());
    Ok(())
}

#[test]
fn cell_files_are_the_reference_input() -> Result<()> {
    let r = reference()?;
    let raw = r["input_raw"].to_vec3::<f32>()?;
    for (i, cloud) in raw.iter().enumerate() {
        let vals = golden::read_official_cells(&golden::official_cells(i))?;
        assert_eq!(vals.len(), 64 * 12);
        for (j, cell) in cloud.iter().enumerate() {
            for (c, &v) in cell.iter().enumerate() {
                assert_eq!(v, vals[j * 12 + c] as f32, "cloud {i} cell {j} ch {c}");
            }
        }
    }
    // input_model = input_raw with the covariance x cov_scale.
    let model = r["input_model"].to_vec3::<f32>()?;
    for (a, b) in raw.iter().flatten().zip(model.iter().flatten()) {
        for c in 0..12 {
            let s = if c < 3 { 1.0 } else { 1000.0 };
            assert!((a[c] * s - b[c]).abs() <= 1e-6 * b[c].abs().max(1.0));
        }
    }
    Ok(())
}

#[test]
fn eval_forward_matches_official() -> Result<()> {
    eval_case(&Device::Cpu)
}

#[test]
fn train_forward_and_gradients_match_official() -> Result<()> {
    train_case(&Device::Cpu)
}

#[cfg(feature = "cuda")]
#[test]
fn eval_forward_matches_official_cuda() -> Result<()> {
    eval_case(&Device::new_cuda(0)?)
}

#[cfg(feature = "cuda")]
#[test]
fn train_forward_and_gradients_match_official_cuda() -> Result<()> {
    train_case(&Device::new_cuda(0)?)
}

fn eval_case(dev: &Device) -> Result<()> {
    let r = reference()?;
    let input = r["input_raw"].to_device(dev)?;
    for net in official_nets(dev)? {
        eprintln!("attention {:?}", net.attention_impl());
        let out = net.forward_detailed(&input, ForwardMode::Eval)?;
        let t = out.tnet_transform.ok_or("no T-Net transform")?;
        check("tnet_transform", &t, &r["tnet_transform"], 1e-4)?;
        // Official features are [batch, emb, n_cells]; ours are channel-last.
        let feats = out.features.transpose(1, 2)?.contiguous()?;
        check(
            "transformer_features",
            &feats,
            &r["transformer_features"],
            1e-4,
        )?;
        check(
            "descriptor_eval",
            &out.descriptor,
            &r["descriptor_eval"],
            1e-4,
        )?;

        // The plain-slice API gives the same descriptors.
        let cells = r["input_raw"].flatten_all()?.to_vec1::<f32>()?;
        let cells = ndt_net::CellBatch::from_rows(cells, r["input_raw"].dim(1)?)?;
        let desc = net.describe(&cells)?;
        let desc = Tensor::from_vec(desc, (3, 32), &Device::Cpu)?;
        check("describe", &desc, &r["descriptor_eval"], 1e-4)?;
    }
    Ok(())
}

/// `net` frozen on every kernel level this CPU runs against the PyTorch tensors `r` (T-Net
/// transform, the features named `features` as `[batch, emb, n_cells]`, descriptors); returns
/// the levels it ran.
fn check_frozen_levels(
    net: &NdtTransformer,
    r: &HashMap<String, Tensor>,
    features: &str,
) -> Result<Vec<ndt_cpu::Isa>> {
    let levels = ndt_cpu::runnable();
    for &level in &levels {
        let frozen = FrozenNet::with_level(net, level)?;
        assert_eq!(frozen.level(), Some(level));
        eprintln!("level {level}");
        let out = frozen.forward_detailed(&r["input_raw"])?;
        let t = out.tnet_transform.ok_or("no T-Net transform")?;
        check("tnet_transform", &t, &r["tnet_transform"], 1e-4)?;
        // PyTorch features are [batch, emb, n_cells]; ours are channel-last.
        let feats = out.features.transpose(1, 2)?.contiguous()?;
        check(features, &feats, &r[features], 1e-4)?;
        check(
            "descriptor_eval",
            &out.descriptor,
            &r["descriptor_eval"],
            1e-4,
        )?;
    }
    Ok(levels)
}

/// The frozen inference model on every kernel level this CPU runs (AVX-512, AVX2 + FMA,
/// portable: packed matmuls, fused encoder, NetVLAD on slices with the 8 clusters padded to
/// 16) against the official PyTorch outputs.
#[test]
fn frozen_net_matches_official_on_every_isa() -> Result<()> {
    let r = reference()?;
    let net = official_net()?;
    let levels = check_frozen_levels(&net, &r, "transformer_features")?;
    eprintln!("frozen net checked against PyTorch on: {levels:?}");
    ndt_cpu::require_env()?;
    Ok(())
}

fn train_case(dev: &Device) -> Result<()> {
    let r = reference()?;
    let input = r["input_raw"].to_device(dev)?;
    for net in official_nets(dev)? {
        eprintln!("attention {:?}", net.attention_impl());
        let out = net.forward_detailed(&input, ForwardMode::Train { dropout: 0.0 })?;
        check(
            "descriptor_train_nodropout",
            &out.descriptor,
            &r["descriptor_train_nodropout"],
            1e-3,
        )?;
        let loss = out.descriptor.sqr()?.sum_all()?;
        let grads = loss.backward()?;
        let trainable = net.trainable();
        let mut checked = 0;
        for (key, expected) in &r {
            let Some(name) = key.strip_prefix("grad.") else {
                continue;
            };
            let (_, var) = trainable
                .iter()
                .find(|(n, _)| *n == name)
                .ok_or(format!("no parameter {name}"))?;
            let g = grads
                .get(var.as_tensor())
                .ok_or(format!("no gradient for {name}"))?;
            check(key, g, expected, 1e-3)?;
            checked += 1;
        }
        assert_eq!(checked, 5, "the reference holds five gradients");

        // Every trainable tensor receives a finite, non-zero gradient.
        let mut without = Vec::new();
        for (name, var) in &trainable {
            match grads.get(var.as_tensor()) {
                Some(g) => {
                    let a = g.abs()?.sum_all()?.to_scalar::<f32>()?;
                    if !(a.is_finite() && a > 0.0) {
                        without.push(format!("{name} (|g| sum {a})"));
                    }
                }
                None => without.push(name.to_string()),
            }
        }
        assert!(without.is_empty(), "tensors without gradient: {without:?}");
    }
    Ok(())
}

#[test]
fn train_forward_updates_running_statistics() -> Result<()> {
    let r = reference()?;
    let net = official_net()?;
    let before = net.named_tensors()["Transformer.bn2.running_mean"]
        .as_tensor()
        .to_vec1::<f32>()?;
    let out = net.forward_detailed(&r["input_raw"], ForwardMode::Train { dropout: 0.0 })?;
    // bn2 normalises conv2's output; its batch mean over all 3 x 64 cells, momentum 0.1.
    let after = net.named_tensors()["Transformer.bn2.running_mean"]
        .as_tensor()
        .to_vec1::<f32>()?;
    drop(out);
    let changed = before
        .iter()
        .zip(&after)
        .filter(|(a, b)| (*a - *b).abs() > 1e-7)
        .count();
    assert!(changed > before.len() / 2, "running_mean barely changed");
    // Eval descriptors now differ from the official eval ones (new running stats) ...
    let e = net.forward_detailed(&r["input_raw"], ForwardMode::Eval)?;
    assert!(rel_err(&e.descriptor, &r["descriptor_eval"])? > 1e-4);
    Ok(())
}

/// The `small` preset (16 clusters, head width 32: every packed stage without padding) against
/// PyTorch (`tests/data/make_small_preset_golden.py`, the model of `benches/torch_net.py` with
/// random perturbed weights): the frozen model on every kernel level this CPU runs, and the
/// candle composition.
#[test]
fn small_preset_matches_pytorch_on_every_isa() -> Result<()> {
    let r =
        candle_core::safetensors::load(data("small_preset_reference.safetensors"), &Device::Cpu)?;
    let mut net = NdtTransformer::from_official(
        data("small_preset_weights.safetensors"),
        NetConfig::small(),
        &Device::Cpu,
    )?;
    let x = &r["input_raw"];
    let levels = check_frozen_levels(&net, &r, "features")?;
    net.set_attention_impl(AttentionImpl::Reference);
    let out = net.forward_detailed(x, ForwardMode::Eval)?;
    check(
        "composition descriptor",
        &out.descriptor,
        &r["descriptor_eval"],
        1e-4,
    )?;
    eprintln!("small preset checked against PyTorch on: {levels:?}");
    ndt_cpu::require_env()?;
    Ok(())
}

#[test]
fn official_checkpoint_round_trips_through_the_pth_export() -> Result<()> {
    // `torch.load(...)['state_dict']` of the golden checkpoint holds num_batches_tracked = 5 in
    // each of its five BatchNorms (read with PyTorch 2 when the export was written).
    let net = official_net()?;
    let counters = net.num_batches_tracked();
    assert_eq!(counters.len(), 5);
    assert!(counters.values().all(|&n| n == 5), "{counters:?}");
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("again.pth.tar");
    net.export_pth(&path)?;
    // Every tensor of the export equals the official file's, bit for bit, counters included.
    let official: HashMap<String, Tensor> = candle_core::pickle::read_all_with_key(
        golden::official_small_checkpoint(),
        Some("state_dict"),
    )?
    .into_iter()
    .collect();
    let ours = candle_core::pickle::read_all_with_key(&path, Some("state_dict"))?;
    assert_eq!(ours.len(), official.len());
    for (name, t) in ours {
        let want = &official[&name];
        assert_eq!(t.dims(), want.dims(), "{name}");
        assert_eq!(t.dtype(), want.dtype(), "{name}");
        let bytes = |t: &Tensor| -> Result<Vec<u64>> {
            Ok(match t.dtype() {
                DType::I64 => vec![t.to_vec0::<i64>()? as u64],
                _ => t
                    .flatten_all()?
                    .to_vec1::<f32>()?
                    .iter()
                    .map(|v| v.to_bits() as u64)
                    .collect(),
            })
        };
        assert_eq!(bytes(&t)?, bytes(want)?, "{name}");
    }
    Ok(())
}
