//! `ndt_net::train::step_gradients` on the real network: a multi-staged step equals
//! backpropagation through the same chunked forward in one graph (the independent reference),
//! and with one chunk it equals the one-pass step; BatchNorm running statistics and counters
//! are updated once per chunk in both.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use ndt_net::train::{
    LossKind, PairRelations, TrainConfig, TrainableModel, chunk_key, step_gradients, step_loss,
};
use ndt_net::{NdtTransformer, NetConfig};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Named tensors as bit patterns.
type Bits = Vec<(String, Vec<u32>)>;

const CLOUDS: usize = 8;

/// A tiny network (BatchNorm, dropout 0.1, one encoder layer), the same weights every call.
fn net() -> Result<NdtTransformer, ndt_net::NetError> {
    let cfg = NetConfig {
        n_cells: 16,
        d_model: 8,
        heads: 2,
        feed_forward: 16,
        layers: 1,
        emb_dims: 16,
        clusters: 4,
        output_dim: 8,
        seed: 3,
        ..NetConfig::paper()
    };
    NdtTransformer::new(cfg, &Device::Cpu)
}

/// Deterministic cells `[CLOUDS, 16, 12]`: means in [-1, 1), small positive-definite
/// covariances.
fn cells() -> candle_core::Result<Tensor> {
    let mut r = ndt_testkit::Lcg::new(9);
    let mut v = Vec::with_capacity(CLOUDS * 16 * 12);
    for _ in 0..CLOUDS * 16 {
        for _ in 0..3 {
            v.push((2.0 * r.unit_f64() - 1.0) as f32);
        }
        let d = [
            0.01 + 0.02 * r.unit_f64(),
            0.01 + 0.02 * r.unit_f64(),
            0.005,
        ];
        for (i, di) in d.iter().enumerate() {
            for j in 0..3 {
                v.push(if i == j { *di as f32 } else { 0.001 });
            }
        }
    }
    Tensor::from_vec(v, (CLOUDS, 16, 12), &Device::Cpu)
}

fn config(split: Option<usize>) -> TrainConfig {
    let mut c = TrainConfig::default();
    c.loss.kind = LossKind::SmoothAp;
    c.loss.smooth_ap.tau = 0.1;
    c.batch.split_size = split;
    c
}

/// Max |a - b| / max |a| over every trainable tensor, and the number of tensors compared.
fn grad_difference(
    net_a: &NdtTransformer,
    a: &GradStore,
    net_b: &NdtTransformer,
    b: &GradStore,
) -> Result<(f64, usize), Box<dyn std::error::Error>> {
    let (mut worst, mut n) = (0f64, 0);
    let vb = net_b.trainable_vars();
    for ((name, va), (name_b, vb)) in net_a.trainable_vars().iter().zip(&vb) {
        assert_eq!(name, name_b);
        let (Some(ga), Some(gb)) = (a.get(va.as_tensor()), b.get(vb.as_tensor())) else {
            assert!(
                a.get(va.as_tensor()).is_none() && b.get(vb.as_tensor()).is_none(),
                "{name}: a gradient on one side only"
            );
            continue;
        };
        let ga: Vec<f32> = ga.flatten_all()?.to_vec1()?;
        let gb: Vec<f32> = gb.flatten_all()?.to_vec1()?;
        let scale = ga.iter().fold(0f64, |m, x| m.max(f64::from(x.abs())));
        let diff = ga
            .iter()
            .zip(&gb)
            .fold(0f64, |m, (x, y)| m.max(f64::from((x - y).abs())));
        if scale > 0.0 {
            worst = worst.max(diff / scale);
        } else {
            assert_eq!(diff, 0.0, "{name}");
        }
        n += 1;
    }
    Ok((worst, n))
}

/// Running statistics and counters of a network, bit for bit.
fn buffers(net: &NdtTransformer) -> Result<Bits, Box<dyn std::error::Error>> {
    let trainable: Vec<String> = net.trainable_vars().into_iter().map(|(n, _)| n).collect();
    let mut out = Vec::new();
    for (name, v) in net.state_vars() {
        if trainable.contains(&name) {
            continue;
        }
        let x: Vec<f32> = v
            .as_tensor()
            .flatten_all()?
            .to_dtype(candle_core::DType::F32)?
            .to_vec1()?;
        out.push((name, x.iter().map(|f| f.to_bits()).collect()));
    }
    for (name, c) in net.state_counters() {
        out.push((name, vec![c as u32]));
    }
    Ok(out)
}

#[test]
fn a_multi_staged_step_equals_backprop_through_the_chunked_forward() -> TestResult {
    let x = cells()?;
    let relations = PairRelations::consecutive_pairs(CLOUDS);
    let step_key = 11;
    let split = 3; // chunks 3 + 3 + 2

    let staged_net = net()?;
    let (staged_loss, staged) = step_gradients(
        &staged_net,
        &x,
        Some(&relations),
        &config(Some(split)),
        step_key,
    )?;

    // Reference: the same chunk forwards (same dropout keys) in ONE graph, then backward.
    let reference_net = net()?;
    let cfg = config(None);
    let mut parts = Vec::new();
    for (c, start) in (0..CLOUDS).step_by(split).enumerate() {
        let len = split.min(CLOUDS - start);
        parts.push(TrainableModel::forward_train(
            &reference_net,
            &x.narrow(0, start, len)?,
            chunk_key(step_key, c),
        )?);
    }
    let desc = Tensor::cat(&parts, 0)?;
    let loss = step_loss(&desc, Some(&relations), &cfg.batch, &cfg.loss)?;
    let reference_loss = f64::from(loss.to_scalar::<f32>()?);
    let reference = loss.backward()?;

    assert!(
        (staged_loss - reference_loss).abs() <= 1e-5 * reference_loss.abs().max(1e-3),
        "loss {staged_loss} vs {reference_loss}"
    );
    let (worst, n) = grad_difference(&staged_net, &staged, &reference_net, &reference)?;
    eprintln!("multi-staged (3+3+2) vs chunked one-graph: {n} tensors, worst relative {worst:.2e}");
    assert!(n > 10, "only {n} gradients compared");
    assert!(worst <= 1e-5, "gradients differ by {worst:e} relative");
    assert_eq!(
        buffers(&staged_net)?,
        buffers(&reference_net)?,
        "running statistics"
    );
    Ok(())
}

#[test]
fn a_one_chunk_multi_staged_step_equals_the_one_pass_step() -> TestResult {
    let x = cells()?;
    let relations = PairRelations::consecutive_pairs(CLOUDS);
    let step_key = 4;
    let staged_net = net()?;
    let (staged_loss, staged) = step_gradients(
        &staged_net,
        &x,
        Some(&relations),
        &config(Some(CLOUDS)),
        step_key,
    )?;
    let one_pass_net = net()?;
    let (one_loss, one) = step_gradients(
        &one_pass_net,
        &x,
        Some(&relations),
        &config(None),
        chunk_key(step_key, 0),
    )?;
    assert!(
        (staged_loss - one_loss).abs() <= 1e-5 * one_loss.abs().max(1e-3),
        "loss {staged_loss} vs {one_loss}"
    );
    let (worst, n) = grad_difference(&staged_net, &staged, &one_pass_net, &one)?;
    eprintln!("multi-staged (one chunk) vs one pass: {n} tensors, worst relative {worst:.2e}");
    assert!(n > 10);
    assert!(worst <= 1e-5, "gradients differ by {worst:e} relative");
    assert_eq!(
        buffers(&staged_net)?,
        buffers(&one_pass_net)?,
        "running statistics"
    );
    Ok(())
}
