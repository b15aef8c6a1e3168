//! Truncated Smooth-AP against the golden values of MinkLoc3Dv2's definition
//! (`ndt_testkit::golden::smoothap_reference`, made with PyTorch in float64): the loss and its
//! gradient with respect to the embeddings within 1e-5, for the Euclidean and cosine
//! similarities, a margin, and queries with fewer positives than are kept.

use std::collections::HashMap;

use candle_core::{DType, Device, Result, Tensor, Var};
use ndt_net::train::{PairMasks, Similarity, SmoothApConfig, truncated_smooth_ap};
use ndt_testkit::golden;

fn golden_tensors() -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(golden::smoothap_reference(), &Device::Cpu)
}

fn mask(t: &Tensor) -> Result<Vec<bool>> {
    Ok(t.flatten_all()?
        .to_dtype(DType::U8)?
        .to_vec1::<u8>()?
        .into_iter()
        .map(|v| v != 0)
        .collect())
}

/// Loss and gradient of `case` in `dtype`; returns the largest absolute differences.
fn check(case: &str, config: &SmoothApConfig, dtype: DType) -> Result<(f64, f64)> {
    let g = golden_tensors()?;
    let get = |k: &str| {
        g.get(&format!("{case}.{k}"))
            .cloned()
            .ok_or_else(|| candle_core::Error::Msg(format!("golden file lacks {case}.{k}")))
    };
    let x = get("embeddings")?;
    let (n, _) = x.dims2()?;
    let masks = PairMasks {
        n,
        positives: mask(&get("positives")?)?,
        negatives: mask(&get("negatives")?)?,
    };
    let var = Var::from_tensor(&x.to_dtype(dtype)?)?;
    let loss = truncated_smooth_ap(var.as_tensor(), &masks, config)?;
    let grads = loss.backward()?;
    let grad = grads
        .get(var.as_tensor())
        .ok_or_else(|| candle_core::Error::Msg("no gradient".into()))?
        .to_dtype(DType::F64)?;
    let want_loss = get("loss")?.flatten_all()?.to_vec1::<f64>()?[0];
    let got_loss = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    let want_grad = get("grad")?;
    let grad_err = (grad - &want_grad)?
        .abs()?
        .flatten_all()?
        .max(0)?
        .to_scalar::<f64>()?;
    // The reference gradient is not trivially zero (the comparison would then prove nothing).
    let scale = want_grad.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
    assert!(scale > 1e-4, "{case}: reference gradient is {scale}");
    Ok(((got_loss - want_loss).abs(), grad_err))
}

fn cases() -> Vec<(&'static str, SmoothApConfig)> {
    let euclid = SmoothApConfig::default();
    vec![
        ("euclid", euclid.clone()),
        (
            "cosine",
            SmoothApConfig {
                similarity: Similarity::Cosine,
                ..euclid.clone()
            },
        ),
        (
            "euclid_margin",
            SmoothApConfig {
                margin: 0.1,
                ..euclid.clone()
            },
        ),
        ("few_pos", euclid),
    ]
}

#[test]
fn loss_and_gradient_match_the_pytorch_reference_in_f64() -> Result<()> {
    for (case, config) in cases() {
        let (loss_err, grad_err) = check(case, &config, DType::F64)?;
        println!("{case}: |loss - ref| {loss_err:.2e}, max |grad - ref| {grad_err:.2e} (f64)");
        assert!(loss_err <= 1e-5, "{case}: loss off by {loss_err}");
        assert!(grad_err <= 1e-5, "{case}: gradient off by {grad_err}");
    }
    Ok(())
}

#[test]
fn loss_and_gradient_match_the_pytorch_reference_in_f32() -> Result<()> {
    // Training runs in f32: the same values to f32 rounding.
    for (case, config) in cases() {
        let (loss_err, grad_err) = check(case, &config, DType::F32)?;
        println!("{case}: |loss - ref| {loss_err:.2e}, max |grad - ref| {grad_err:.2e} (f32)");
        assert!(loss_err <= 1e-5, "{case}: loss off by {loss_err}");
        assert!(grad_err <= 1e-5, "{case}: gradient off by {grad_err}");
    }
    Ok(())
}

#[test]
fn bad_masks_and_batches_without_positives_are_errors() -> Result<()> {
    let x = Tensor::from_vec(vec![0f64, 1.0, 2.0, 3.0], (2, 2), &Device::Cpu)?;
    let config = SmoothApConfig::default();
    let none = PairMasks {
        n: 2,
        positives: vec![false; 4],
        negatives: vec![false, true, true, false],
    };
    let err = truncated_smooth_ap(&x, &none, &config).unwrap_err();
    assert!(err.to_string().contains("no query"), "{err}");
    let both = PairMasks {
        n: 2,
        positives: vec![false, true, false, false],
        negatives: vec![false, true, false, false],
    };
    let err = truncated_smooth_ap(&x, &both, &config).unwrap_err();
    assert!(err.to_string().contains("both"), "{err}");
    let wrong = PairMasks {
        n: 3,
        positives: vec![false; 9],
        negatives: vec![false; 9],
    };
    assert!(truncated_smooth_ap(&x, &wrong, &config).is_err());
    Ok(())
}

/// Multi-staged backpropagation (chunks of 5 over 23 embeddings) gives the loss and parameter
/// gradients of one-pass backpropagation, for a per-row model (two layers, no batch statistics).
#[test]
fn multi_staged_backward_equals_one_pass_backpropagation() -> Result<()> {
    use ndt_net::train::multi_staged_backward;
    let dev = Device::Cpu;
    let mut lcg = ndt_testkit::Lcg::new(11);
    let (n, d_in, d_hidden, d_out) = (23usize, 7usize, 9usize, 5usize);
    let mut values = |len: usize| -> Vec<f64> { (0..len).map(|_| lcg.unit_f64() - 0.5).collect() };
    let inputs = Tensor::from_vec(values(n * d_in), (n, d_in), &dev)?;
    let w1 = Var::from_tensor(&Tensor::from_vec(
        values(d_in * d_hidden),
        (d_in, d_hidden),
        &dev,
    )?)?;
    let w2 = Var::from_tensor(&Tensor::from_vec(
        values(d_hidden * d_out),
        (d_hidden, d_out),
        &dev,
    )?)?;
    let embed = |rows: std::ops::Range<usize>| -> Result<Tensor> {
        inputs
            .narrow(0, rows.start, rows.len())?
            .matmul(w1.as_tensor())?
            .tanh()?
            .matmul(w2.as_tensor())
    };
    // Places on a line: positives within 1.5, negatives beyond 4.
    let at: Vec<f64> = (0..n)
        .map(|i| (i % 8) as f64 * 0.9 + (i / 8) as f64 * 0.1)
        .collect();
    let mut masks = PairMasks {
        n,
        positives: vec![false; n * n],
        negatives: vec![false; n * n],
    };
    for i in 0..n {
        for j in 0..n {
            let d = (at[i] - at[j]).abs();
            masks.positives[i * n + j] = i != j && d <= 1.5;
            masks.negatives[i * n + j] = d > 4.0;
        }
    }
    let config = SmoothApConfig::default();
    let loss = |x: &Tensor| truncated_smooth_ap(x, &masks, &config);

    let one_pass = loss(&embed(0..n)?)?;
    let want = one_pass.backward()?;
    let vars = [w1.clone(), w2.clone()];
    let (value, got) = multi_staged_backward(n, 5, &vars, |r, _graph| embed(r), loss)?;
    assert!((value - one_pass.to_scalar::<f64>()?).abs() < 1e-12);
    for v in &vars {
        let (a, b) = (
            want.get(v.as_tensor()).expect("one-pass gradient"),
            got.get(v.as_tensor()).expect("multi-staged gradient"),
        );
        let err = (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
        let scale = a.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
        assert!(scale > 1e-6, "the gradient is not trivially zero ({scale})");
        assert!(
            err <= 1e-12 * (1.0 + scale),
            "gradients differ by {err} (scale {scale})"
        );
    }
    assert!(multi_staged_backward(n, 0, &vars, |r, _| embed(r), loss).is_err());
    Ok(())
}
