//! The fused bias add (+ ReLU) whose backward's bias gradient is one column sum.

use candle_core::{CpuStorage, CustomOp2, Device, Layout, Result, Shape, Tensor};

use super::{check_vec, col_reduce, contiguous, dims2, map_rows, values};

/// `act(y + b)` on `[rows, C]` with `b: [C]`.
struct BiasAct {
    relu: bool,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "ndt-bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = dims2(l1, "bias_act input")?;
        check_vec(l2, cols, "bias_act bias")?;
        let (y, b) = (contiguous(s1, l1, "y")?, contiguous(s2, l2, "b")?);
        let relu = self.relu;
        let out = map_rows(rows, cols, |r, o| {
            for ((o, &v), &bv) in o.iter_mut().zip(&y[r * cols..(r + 1) * cols]).zip(b) {
                let s = v + bv;
                *o = if relu && s < 0.0 { 0.0 } else { s };
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((rows, cols))))
    }

    fn bwd(
        &self,
        _y: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, cols) = grad.dims2()?;
        let g = values(grad)?;
        let dy = if self.relu {
            let out = values(res)?;
            let masked: Vec<f32> = g
                .iter()
                .zip(&out)
                .map(|(&g, &o)| if o > 0.0 { g } else { 0.0 })
                .collect();
            masked
        } else {
            g
        };
        let db = col_reduce(rows, cols, 1, |r, acc| {
            for (a, &v) in acc.iter_mut().zip(&dy[r * cols..(r + 1) * cols]) {
                *a += v;
            }
        });
        let db: Vec<f32> = db.iter().map(|&v| v as f32).collect();
        let dev = grad.device();
        Ok((
            Some(Tensor::from_vec(dy, (rows, cols), dev)?),
            Some(Tensor::from_vec(db, cols, b.device())?),
        ))
    }
}

/// `act(y + b)` (act = ReLU when `relu`) for `y: [rows, C]`, `b: [C]`, with a backward whose
/// bias gradient is one column sum. Other devices: the candle composition.
pub(crate) fn bias_act(y: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
    if !matches!(y.device(), Device::Cpu) || y.rank() != 2 {
        let s = y.broadcast_add(b)?;
        return if relu { s.relu() } else { Ok(s) };
    }
    y.contiguous()?
        .apply_op2(&b.contiguous()?, BiasAct { relu })
}
