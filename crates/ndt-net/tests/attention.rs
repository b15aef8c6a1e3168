//! The fused attention against the plain candle reference: outputs (1e-5), gradients (1e-4),
//! dropout masks, determinism and input checks.
//!
//! Tolerance convention ("absolute-relative"): `|fused - reference| <= tol * (1 + |reference|)`
//! for every element.

use candle_core::{DType, Device, Result, Tensor, Var};
use ndt_net::attention::{
    AttentionDropout, AttentionKernel, attention, attention_with_kernel, reference_attention,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `[b, h, n, d]` uniform in `[-amp, amp]`, seeded.
fn rand_tensor(shape: (usize, usize, usize, usize), amp: f32, seed: u64) -> Result<Tensor> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    let data: Vec<f32> = (0..n).map(|_| rng.random_range(-amp..amp)).collect();
    Tensor::from_vec(data, shape, &Device::Cpu)
}

/// q, k, v for `[b, h, nq, d]` queries and `nk` keys; q is scaled up so the softmax is peaky.
fn qkv(
    b: usize,
    h: usize,
    nq: usize,
    nk: usize,
    d: usize,
    seed: u64,
) -> Result<(Tensor, Tensor, Tensor)> {
    Ok((
        rand_tensor((b, h, nq, d), 3.0, seed)?,
        rand_tensor((b, h, nk, d), 1.0, seed + 1)?,
        rand_tensor((b, h, nk, d), 1.0, seed + 2)?,
    ))
}

/// Asserts `|a - b| <= tol * (1 + |b|)` element-wise; returns the worst ratio seen.
fn check_close(what: &str, a: &Tensor, b: &Tensor, tol: f32) -> Result<f32> {
    assert_eq!(a.dims(), b.dims(), "{what}: shapes");
    let a = a.flatten_all()?.to_vec1::<f32>()?;
    let b = b.flatten_all()?.to_vec1::<f32>()?;
    let mut worst = 0.0f32;
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        let err = (x - y).abs() / (1.0 + y.abs());
        assert!(
            err <= tol,
            "{what}: element {i}: fused {x} vs reference {y} (err {err:e} > {tol:e})"
        );
        worst = worst.max(err);
    }
    Ok(worst)
}

/// (batch, heads, nq, nk, head_dim): seq 1, seq not a multiple of the 64-row / 256-column tiles,
/// several tiles, head_dim 16/32/64 and one not a multiple of 16 (portable kernels), batch > 1,
/// and a cross-attention case nq != nk.
const SHAPES: [(usize, usize, usize, usize, usize); 8] = [
    (1, 1, 1, 1, 16),
    (1, 2, 1, 1, 64),
    (2, 3, 37, 37, 16),
    (2, 2, 129, 129, 32),
    (1, 4, 300, 300, 64),
    (1, 1, 70, 70, 24),
    (1, 2, 50, 81, 32),
    (3, 1, 65, 257, 64),
];

const DROPOUTS: [AttentionDropout; 2] = [
    AttentionDropout { p: 0.0, seed: 0 },
    AttentionDropout { p: 0.3, seed: 42 },
];

#[test]
fn forward_matches_reference() -> Result<()> {
    for (i, &(b, h, nq, nk, d)) in SHAPES.iter().enumerate() {
        let (q, k, v) = qkv(b, h, nq, nk, d, 100 + 10 * i as u64)?;
        for dropout in DROPOUTS {
            let reference = reference_attention(&q, &k, &v, &dropout)?;
            for kernel in [AttentionKernel::Auto, AttentionKernel::Portable] {
                let fused = attention_with_kernel(&q, &k, &v, &dropout, kernel)?;
                let what = format!("{:?} {kernel:?} p={}", (b, h, nq, nk, d), dropout.p);
                check_close(&what, &fused, &reference, 1e-5)?;
            }
        }
    }
    Ok(())
}

#[test]
fn forward_matches_reference_at_paper_seq_len() -> Result<()> {
    let (q, k, v) = qkv(1, 1, 2000, 2000, 64, 7)?;
    for dropout in DROPOUTS {
        let fused = attention(&q, &k, &v, &dropout)?;
        let reference = reference_attention(&q, &k, &v, &dropout)?;
        check_close(
            &format!("seq 2000 p={}", dropout.p),
            &fused,
            &reference,
            1e-5,
        )?;
    }
    Ok(())
}

/// Gradients of `sum(out * w)` for q, k, v through `f`.
fn grads(
    f: impl Fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>,
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    w: &Tensor,
) -> Result<[Tensor; 3]> {
    let (qv, kv, vv) = (
        Var::from_tensor(q)?,
        Var::from_tensor(k)?,
        Var::from_tensor(v)?,
    );
    let out = f(qv.as_tensor(), kv.as_tensor(), vv.as_tensor())?;
    let loss = (out * w)?.sum_all()?;
    let g = loss.backward()?;
    let get = |x: &Var, name: &str| {
        g.get(x.as_tensor())
            .cloned()
            .ok_or_else(|| candle_core::Error::Msg(format!("no gradient for {name}")))
    };
    Ok([get(&qv, "q")?, get(&kv, "k")?, get(&vv, "v")?])
}

#[test]
fn gradients_match_reference() -> Result<()> {
    for (i, &(b, h, nq, nk, d)) in SHAPES.iter().enumerate() {
        let (q, k, v) = qkv(b, h, nq, nk, d, 500 + 10 * i as u64)?;
        let w = rand_tensor((b, h, nq, d), 1.0, 900 + i as u64)?;
        for dropout in DROPOUTS {
            let want = grads(
                |q, k, v| reference_attention(q, k, v, &dropout),
                &q,
                &k,
                &v,
                &w,
            )?;
            for kernel in [AttentionKernel::Auto, AttentionKernel::Portable] {
                let got = grads(
                    |q, k, v| attention_with_kernel(q, k, v, &dropout, kernel),
                    &q,
                    &k,
                    &v,
                    &w,
                )?;
                for (name, g, r) in [
                    ("dq", &got[0], &want[0]),
                    ("dk", &got[1], &want[1]),
                    ("dv", &got[2], &want[2]),
                ] {
                    let what = format!("{name} {:?} {kernel:?} p={}", (b, h, nq, nk, d), dropout.p);
                    check_close(&what, g, r, 1e-4)?;
                }
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_flow_through_non_contiguous_inputs() -> Result<()> {
    // The model's layout: [batch, seq, heads, head_dim] transposed to [batch, heads, seq, head_dim].
    let x = rand_tensor((2, 45, 4, 16), 2.0, 3)?;
    let w = rand_tensor((2, 4, 45, 16), 1.0, 4)?;
    let dropout = AttentionDropout { p: 0.1, seed: 9 };
    let run = |fused: bool| -> Result<(Tensor, Tensor)> {
        let xv = Var::from_tensor(&x)?;
        let t = xv.as_tensor().transpose(1, 2)?;
        let out = if fused {
            attention(&t, &t, &t, &dropout)?
        } else {
            reference_attention(&t, &t, &t, &dropout)?
        };
        let loss = (&out * &w)?.sum_all()?;
        let g = loss.backward()?;
        let gx = g
            .get(xv.as_tensor())
            .cloned()
            .ok_or_else(|| candle_core::Error::Msg("no grad".into()))?;
        Ok((out, gx))
    };
    let (out_f, g_f) = run(true)?;
    let (out_r, g_r) = run(false)?;
    check_close("shared q=k=v output", &out_f, &out_r, 1e-5)?;
    check_close("shared q=k=v gradient", &g_f, &g_r, 1e-4)?;
    Ok(())
}

#[test]
fn deterministic_and_thread_count_independent() -> Result<()> {
    let (q, k, v) = qkv(2, 4, 333, 333, 64, 11)?;
    let w = rand_tensor((2, 4, 333, 64), 1.0, 12)?;
    let dropout = AttentionDropout { p: 0.2, seed: 5 };
    let run = || -> Result<Vec<Vec<f32>>> {
        let out = attention(&q, &k, &v, &dropout)?;
        let g = grads(|q, k, v| attention(q, k, v, &dropout), &q, &k, &v, &w)?;
        let mut all = vec![out.flatten_all()?.to_vec1::<f32>()?];
        for t in &g {
            all.push(t.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(all)
    };
    let first = run()?;
    assert_eq!(first, run()?, "same seed, same output and gradients");
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?
        .install(run)?;
    assert_eq!(first, one_thread, "bitwise equal with one thread");
    let other_seed = attention(&q, &k, &v, &AttentionDropout { p: 0.2, seed: 6 })?;
    assert_ne!(
        first[0],
        other_seed.flatten_all()?.to_vec1::<f32>()?,
        "another seed, another mask"
    );
    Ok(())
}

#[test]
fn dropout_mask_is_the_documented_one() -> Result<()> {
    // With v = one-hot of the key index, out[.., r, c] = P[r, c] * keep(r, c) / (1 - p).
    let (b, h, n) = (1, 2, 48);
    let dropout = AttentionDropout { p: 0.5, seed: 77 };
    let q = rand_tensor((b, h, n, n), 1.0, 1)?;
    let k = rand_tensor((b, h, n, n), 1.0, 2)?;
    let v = Tensor::eye(n, DType::F32, &Device::Cpu)?
        .reshape((1, 1, n, n))?
        .broadcast_as((b, h, n, n))?;
    let out = attention(&q, &k, &v, &dropout)?
        .squeeze(0)?
        .to_vec3::<f32>()?;
    let mut dropped = 0;
    for (hh, rows) in out.iter().enumerate() {
        for (r, row) in rows.iter().enumerate() {
            for (c, &x) in row.iter().enumerate() {
                let keep = dropout.keeps(0, hh, r, c)?;
                assert_eq!(keep, x > 0.0, "head {hh} row {r} col {c}: {x}");
                dropped += usize::from(!keep);
            }
        }
    }
    let rate = dropped as f64 / (h * n * n) as f64;
    assert!((rate - 0.5).abs() < 0.05, "drop rate {rate}");
    Ok(())
}

#[test]
fn bad_inputs_are_errors() -> Result<()> {
    let (q, k, v) = qkv(1, 2, 10, 10, 16, 1)?;
    let none = AttentionDropout::NONE;
    assert!(attention(&q.to_dtype(DType::F64)?, &k, &v, &none).is_err());
    assert!(attention(&q.reshape((2, 10, 16))?, &k, &v, &none).is_err());
    let (_, k3, v3) = qkv(1, 3, 10, 10, 16, 1)?;
    assert!(attention(&q, &k3, &v, &none).is_err());
    assert!(attention(&q, &k, &v3, &none).is_err());
    let (_, k8, v8) = qkv(1, 2, 10, 10, 8, 1)?;
    assert!(attention(&q, &k8, &v8, &none).is_err());
    for p in [1.0, -0.5, f32::NAN] {
        let bad = AttentionDropout { p, seed: 0 };
        assert!(attention(&q, &k, &v, &bad).is_err(), "p = {p}");
        assert!(reference_attention(&q, &k, &v, &bad).is_err(), "p = {p}");
    }
    Ok(())
}
