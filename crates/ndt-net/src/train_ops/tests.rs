//! Each fused op against its candle composition: forward values and input gradients.

use candle_core::{Device, Result, Tensor, Var};

use super::*;

/// Max |a - b| relative to max |b|.
fn rel(a: &Tensor, b: &Tensor) -> Result<f32> {
    let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
    let s = b.abs()?.max_all()?.to_scalar::<f32>()?.max(1e-12);
    Ok(d / s)
}

fn randn(shape: &[usize], seed: u64) -> Result<Tensor> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 4.0 - 2.0).collect();
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// Forward values and the gradients of a random linear functional of the output, fused vs
/// composed, for inputs `vars`.
fn compare(
    vars: &[Var],
    fused: impl Fn(&[Tensor]) -> Result<Tensor>,
    composed: impl Fn(&[Tensor]) -> Result<Tensor>,
    tol: f32,
) -> Result<()> {
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let (yf, yc) = (fused(&ts)?, composed(&ts)?);
    assert_eq!(yf.dims(), yc.dims());
    assert!(rel(&yf, &yc)? < tol, "forward differs: {}", rel(&yf, &yc)?);
    let probe = randn(yf.dims(), 99)?;
    let gf = (&yf * &probe)?.sum_all()?.backward()?;
    let gc = (&yc * &probe)?.sum_all()?.backward()?;
    for (i, v) in vars.iter().enumerate() {
        let (a, b) = (
            gf.get(v.as_tensor()).expect("fused grad"),
            gc.get(v.as_tensor()).expect("composed grad"),
        );
        let r = rel(a, b)?;
        assert!(r < tol, "gradient of input {i} differs: {r}");
    }
    Ok(())
}

#[test]
fn bias_act_matches_candle() -> Result<()> {
    for relu in [false, true] {
        let vars = [
            Var::from_tensor(&randn(&[600, 37], 1)?)?,
            Var::from_tensor(&randn(&[37], 2)?)?,
        ];
        compare(
            &vars,
            |t| bias_act(&t[0], &t[1], relu),
            |t| {
                let s = t[0].broadcast_add(&t[1])?;
                if relu { s.relu() } else { Ok(s) }
            },
            1e-5,
        )?;
    }
    Ok(())
}

#[test]
fn batch_norm_matches_candle_composition() -> Result<()> {
    for relu in [false, true] {
        let vars = [
            Var::from_tensor(&(randn(&[700, 19], 3)? * 3.0)?.affine(1.0, 0.5)?)?,
            Var::from_tensor(&randn(&[19], 4)?)?,
            Var::from_tensor(&randn(&[19], 5)?)?,
        ];
        compare(
            &vars,
            |t| {
                let (y, _, _) =
                    batch_norm_train(&t[0], &t[1], &t[2], 1e-5, relu)?.expect("cpu path");
                Ok(y)
            },
            |t| {
                let mean = t[0].mean_keepdim(0)?;
                let c = t[0].broadcast_sub(&mean)?;
                let var = c.sqr()?.mean_keepdim(0)?;
                let y = c
                    .broadcast_div(&(var + 1e-5)?.sqrt()?)?
                    .broadcast_mul(&t[1])?
                    .broadcast_add(&t[2])?;
                if relu { y.relu() } else { Ok(y) }
            },
            1e-4,
        )?;
    }
    // The returned statistics are the batch mean and biased variance.
    let x = randn(&[300, 3], 6)?;
    let ones = Tensor::ones(3, candle_core::DType::F32, &Device::Cpu)?;
    let (_, mean, var) =
        batch_norm_train(&x, &ones, &ones.zeros_like()?, 1e-5, false)?.expect("cpu path");
    let want_mean = x.mean(0)?.to_vec1::<f32>()?;
    let want_var = x.broadcast_sub(&x.mean_keepdim(0)?)?.sqr()?.mean(0)?;
    for c in 0..3 {
        assert!((mean[c] - want_mean[c]).abs() < 1e-5);
        assert!((var[c] - want_var.to_vec1::<f32>()?[c]).abs() < 1e-5);
    }
    Ok(())
}

#[test]
fn layer_norm_matches_candle_composition() -> Result<()> {
    let vars = [
        Var::from_tensor(&randn(&[513, 24], 7)?.affine(2.0, 0.3)?)?,
        Var::from_tensor(&randn(&[24], 8)?)?,
        Var::from_tensor(&randn(&[24], 9)?)?,
    ];
    compare(
        &vars,
        |t| Ok(layer_norm_train(&t[0], &t[1], &t[2], 1e-5)?.expect("cpu path")),
        |t| candle_nn::ops::layer_norm_slow(&t[0], &t[1], &t[2], 1e-5),
        1e-4,
    )
}

#[test]
fn linear_max_matches_candle_composition() -> Result<()> {
    // 3 clouds of 50 cells, 200 outputs: two column blocks, the second partial.
    let vars = [
        Var::from_tensor(&randn(&[150, 16], 10)?)?,
        Var::from_tensor(&randn(&[200, 16], 11)?)?,
    ];
    compare(
        &vars,
        |t| linear_max(&t[0], &t[1], 50),
        |t| t[0].matmul(&t[1].t()?)?.reshape((3, 50, 200))?.max(1),
        1e-5,
    )
}

#[test]
fn reductions_do_not_depend_on_the_thread_count() -> Result<()> {
    let x = randn(&[5000, 33], 12)?;
    let w = randn(&[33], 13)?;
    let b = randn(&[33], 14)?;
    let run = |threads: usize| -> Result<Vec<f32>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        pool.install(|| {
            let (y, _, _) = batch_norm_train(&x, &w, &b, 1e-5, true)?.expect("cpu path");
            values(&y)
        })
    };
    assert_eq!(run(1)?, run(3)?);
    Ok(())
}
