//! Building blocks on channel-last rows `[rows, channels]`: linear maps (1x1 convolutions as
//! matmuls), BatchNorm with PyTorch running statistics, LayerNorm with a backward, seeded dropout.

use candle_core::{D, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::train_ops;

/// BatchNorm and LayerNorm epsilon (PyTorch default).
pub(crate) const NORM_EPS: f64 = 1e-5;
/// BatchNorm momentum, PyTorch convention: `running = (1 - m) running + m batch`.
pub(crate) const BN_MOMENTUM: f64 = 0.1;

/// Whether a forward pass trains (batch statistics, dropout, graph kept) or evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Running statistics, no dropout, weights detached (no graph, no gradient).
    Eval,
    /// Batch statistics (running ones updated), dropout, differentiable ops only.
    Train,
}

/// A parameter as used in a forward pass: attached to the graph in train mode, detached (so no
/// graph is recorded and intermediates are freed at once) in eval mode.
pub(crate) fn param(v: &Var, mode: Mode) -> Tensor {
    match mode {
        Mode::Train => v.as_tensor().clone(),
        Mode::Eval => v.as_detached_tensor(),
    }
}

/// `x . w^T (+ b)` for rows `x: [rows, in]` and a weight `[out, in, ...]` (trailing 1x1 dims of a
/// convolution are squeezed). No copy of `w`: the matmul reads it transposed.
pub(crate) fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> candle_core::Result<Tensor> {
    linear_act(x, w, b, false)
}

/// [`linear`] followed by a ReLU when `relu`; bias and ReLU are one fused op with a backward
/// (see [`crate::train_ops::bias_act`]).
pub(crate) fn linear_act(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    relu: bool,
) -> candle_core::Result<Tensor> {
    let out = w.dim(0)?;
    let inp = w.elem_count() / out;
    let w = if w.rank() == 2 {
        w.clone()
    } else {
        w.reshape((out, inp))?
    };
    let y = x.matmul(&w.t()?)?;
    match (b, y.rank()) {
        (Some(b), 2) => train_ops::bias_act(&y, b, relu),
        (Some(b), _) => {
            let s = y.broadcast_add(b)?;
            if relu { s.relu() } else { Ok(s) }
        }
        (None, _) if relu => y.relu(),
        (None, _) => Ok(y),
    }
}

/// BatchNorm over the rows of `[rows, channels]` (= PyTorch BatchNorm1d/2d with the channel dim
/// moved last), with running statistics.
pub(crate) struct BatchNorm {
    pub weight: Var,
    pub bias: Var,
    pub running_mean: Var,
    pub running_var: Var,
}

impl BatchNorm {
    /// Eval BatchNorm as `y = x * s + t`: `s = w / sqrt(rv + eps)`, `t = b - rm * s` (`[C]`
    /// each, detached).
    pub fn eval_scale_shift(&self) -> candle_core::Result<(Tensor, Tensor)> {
        let w = self.weight.as_detached_tensor();
        let b = self.bias.as_detached_tensor();
        let rv = self.running_var.as_detached_tensor();
        let rm = self.running_mean.as_detached_tensor();
        let s = (w / (rv + NORM_EPS)?.sqrt()?)?;
        let t = (b - (rm * &s)?)?;
        Ok((s, t))
    }

    /// Train: normalise with the biased batch variance, update running stats with the unbiased
    /// one (momentum 0.1). Eval: normalise with the running statistics.
    pub fn forward(&self, x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
        self.forward_act(x, mode, false)
    }

    /// [`Self::forward`] followed by a ReLU when `relu` (fused into one op with a backward in
    /// train mode on the CPU, see [`crate::train_ops::batch_norm_train`]).
    pub fn forward_act(&self, x: &Tensor, mode: Mode, relu: bool) -> candle_core::Result<Tensor> {
        let w = param(&self.weight, mode);
        let b = param(&self.bias, mode);
        let act = |y: Tensor| if relu { y.relu() } else { Ok(y) };
        match mode {
            Mode::Eval => {
                let (s, t) = self.eval_scale_shift()?;
                act(x.broadcast_mul(&s)?.broadcast_add(&t)?)
            }
            Mode::Train => {
                let n = x.dim(0)?;
                let (y, mean, var) = match train_ops::batch_norm_train(x, &w, &b, NORM_EPS, relu)? {
                    Some((y, mean, var)) => {
                        let dev = x.device();
                        let c = mean.len();
                        (
                            y,
                            Tensor::from_vec(mean, (1, c), dev)?,
                            Tensor::from_vec(var, (1, c), dev)?,
                        )
                    }
                    None => {
                        let mean = x.mean_keepdim(0)?;
                        let centred = x.broadcast_sub(&mean)?;
                        let var = centred.sqr()?.mean_keepdim(0)?;
                        let y = centred
                            .broadcast_div(&(&var + NORM_EPS)?.sqrt()?)?
                            .broadcast_mul(&w)?
                            .broadcast_add(&b)?;
                        (act(y)?, mean, var)
                    }
                };
                let m = BN_MOMENTUM;
                let unbiased = if n > 1 {
                    (var.detach().squeeze(0)? * (n as f64 / (n - 1) as f64))?
                } else {
                    var.detach().squeeze(0)?
                };
                let rm = ((self.running_mean.as_detached_tensor() * (1.0 - m))?
                    + (mean.detach().squeeze(0)? * m)?)?;
                let rv = ((self.running_var.as_detached_tensor() * (1.0 - m))? + (unbiased * m)?)?;
                self.running_mean.set(&rm)?;
                self.running_var.set(&rv)?;
                Ok(y)
            }
        }
    }
}

/// LayerNorm over the last dim (eps 1e-5): the fused candle kernel in eval, the differentiable
/// composition in train (the fused kernel has no backward).
pub(crate) fn layer_norm(x: &Tensor, w: &Var, b: &Var, mode: Mode) -> candle_core::Result<Tensor> {
    let (wt, bt) = (param(w, mode), param(b, mode));
    match mode {
        Mode::Eval => candle_nn::ops::layer_norm(x, &wt, &bt, NORM_EPS as f32),
        Mode::Train => match train_ops::layer_norm_train(x, &wt, &bt, NORM_EPS)? {
            Some(y) => Ok(y),
            None => candle_nn::ops::layer_norm_slow(x, &wt, &bt, NORM_EPS as f32),
        },
    }
}

/// Softmax over the last dim: fused in eval, differentiable in train.
pub(crate) fn softmax_last(x: &Tensor, mode: Mode) -> candle_core::Result<Tensor> {
    match mode {
        Mode::Eval => candle_nn::ops::softmax_last_dim(x),
        Mode::Train => candle_nn::ops::softmax(x, D::Minus1),
    }
}

/// `x / max(||x||_2, 1e-12)` along `dim` (torch `F.normalize`).
pub(crate) fn l2_normalize(x: &Tensor, dim: usize) -> candle_core::Result<Tensor> {
    let norm = x
        .sqr()?
        .sum_keepdim(dim)?
        .sqrt()?
        .clamp(1e-12f32, f32::MAX)?;
    x.broadcast_div(&norm)
}

/// Inverted dropout with a mask drawn from a ChaCha stream keyed by `(seed, stream)`:
/// deterministic for a given seed. Identity when `p == 0`.
pub(crate) fn dropout(x: &Tensor, p: f32, seed: u64, stream: u64) -> candle_core::Result<Tensor> {
    if p <= 0.0 {
        return Ok(x.clone());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    let keep = 1.0 - p;
    let scale = 1.0 / keep;
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| {
            if rng.random::<f32>() < keep {
                scale
            } else {
                0.0
            }
        })
        .collect();
    let mask = Tensor::from_vec(mask, x.shape(), x.device())?;
    x.mul(&mask)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn var(v: &[f32]) -> Var {
        Var::new(v, &Device::Cpu).expect("var")
    }

    /// Train-mode BatchNorm against the PyTorch formulas computed by hand in f64.
    #[test]
    fn batch_norm_matches_pytorch_convention() -> candle_core::Result<()> {
        let x = [[1.0f32, -2.0], [3.0, 0.5], [2.0, 4.0], [-1.0, 1.5]];
        let bn = BatchNorm {
            weight: var(&[1.5, 0.5]),
            bias: var(&[0.1, -0.2]),
            running_mean: var(&[0.3, -0.1]),
            running_var: var(&[2.0, 0.7]),
        };
        let xt = Tensor::new(&x, &Device::Cpu)?;
        let y = bn.forward(&xt, Mode::Train)?.to_vec2::<f32>()?;
        let rm = bn.running_mean.as_tensor().to_vec1::<f32>()?;
        let rv = bn.running_var.as_tensor().to_vec1::<f32>()?;
        let (w, b, rm0, rv0) = ([1.5, 0.5], [0.1, -0.2], [0.3, -0.1], [2.0, 0.7]);
        for c in 0..2 {
            let col: Vec<f64> = x.iter().map(|r| r[c] as f64).collect();
            let mean = col.iter().sum::<f64>() / 4.0;
            let biased = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 4.0;
            for (r, v) in col.iter().enumerate() {
                let want = (v - mean) / (biased + NORM_EPS).sqrt() * w[c] + b[c];
                assert!((y[r][c] as f64 - want).abs() < 1e-5);
            }
            assert!((rm[c] as f64 - (0.9 * rm0[c] + 0.1 * mean)).abs() < 1e-6);
            let unbiased = biased * 4.0 / 3.0;
            assert!((rv[c] as f64 - (0.9 * rv0[c] + 0.1 * unbiased)).abs() < 1e-6);
        }
        // Eval uses the (updated) running statistics.
        let e = bn.forward(&xt, Mode::Eval)?.to_vec2::<f32>()?;
        for c in 0..2 {
            let s = w[c] / (rv[c] as f64 + NORM_EPS).sqrt();
            let want = (x[1][c] as f64 - rm[c] as f64) * s + b[c];
            assert!((e[1][c] as f64 - want).abs() < 1e-5);
        }
        Ok(())
    }

    #[test]
    fn dropout_keeps_expected_fraction_and_scales() -> candle_core::Result<()> {
        let x = Tensor::ones((100, 100), candle_core::DType::F32, &Device::Cpu)?;
        let y = dropout(&x, 0.25, 1, 2)?.flatten_all()?.to_vec1::<f32>()?;
        let kept = y.iter().filter(|v| **v != 0.0).count();
        assert!((7000..8000).contains(&kept), "{kept}");
        assert!(
            y.iter()
                .all(|v| *v == 0.0 || (*v - 1.0 / 0.75).abs() < 1e-6)
        );
        assert_eq!(y, dropout(&x, 0.25, 1, 2)?.flatten_all()?.to_vec1::<f32>()?);
        Ok(())
    }
}
