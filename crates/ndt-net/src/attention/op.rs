//! The candle `CustomOp3` wrapping the fused CPU forward and backward, and the shape checks.

use candle_core::{CpuStorage, DType, Layout, Result, Shape, Storage, Tensor, bail};

use super::backward::{BwdInputs, backward};
use super::forward::{Dims, forward};
use super::kernels::Isa;
use super::mask::DropoutPlan;
use crate::train_ops::Saved;

/// Checks q `[batch, heads, nq, d]`, k and v `[batch, heads, nk, d]`, all f32 on one device.
pub(crate) fn check_inputs(q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Dims> {
    for (name, t) in [("q", q), ("k", k), ("v", v)] {
        if t.dtype() != DType::F32 {
            bail!("attention: {name} must be f32, got {:?}", t.dtype());
        }
        if t.rank() != 4 {
            bail!(
                "attention: {name} must be [batch, heads, seq, head_dim], got shape {:?}",
                t.dims()
            );
        }
    }
    if !q.device().same_device(k.device()) || !q.device().same_device(v.device()) {
        bail!("attention: q, k and v must be on the same device");
    }
    let (batch, heads, nq, d) = q.dims4()?;
    let (kb, kh, nk, kd) = k.dims4()?;
    if (kb, kh, kd) != (batch, heads, d) {
        bail!(
            "attention: k {:?} does not match q {:?} in batch, heads or head_dim",
            k.dims(),
            q.dims()
        );
    }
    if v.dims() != k.dims() {
        bail!(
            "attention: v {:?} must have the shape of k {:?}",
            v.dims(),
            k.dims()
        );
    }
    if d == 0 {
        bail!("attention: head_dim must be > 0");
    }
    if nk == 0 && nq > 0 {
        bail!("attention: k and v need at least one key (softmax over zero keys is undefined)");
    }
    Ok(Dims {
        batch,
        heads,
        nq,
        nk,
        d,
    })
}

/// The contiguous f32 slice of a CPU tensor storage.
fn cpu_slice<'a>(storage: &'a CpuStorage, layout: &Layout, name: &str) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("fused attention: {name} must be contiguous"),
    }
}

/// Dims from the three layouts (validated again: the op can be applied directly).
fn dims_of(lq: &Layout, lk: &Layout, lv: &Layout) -> Result<Dims> {
    let (batch, heads, nq, d) = lq.shape().dims4()?;
    let (kb, kh, nk, kd) = lk.shape().dims4()?;
    if (kb, kh, kd) != (batch, heads, d)
        || lv.shape() != lk.shape()
        || d == 0
        || (nk == 0 && nq > 0)
    {
        bail!(
            "fused attention: bad shapes q {:?} k {:?} v {:?}",
            lq.dims(),
            lk.dims(),
            lv.dims()
        );
    }
    Ok(Dims {
        batch,
        heads,
        nq,
        nk,
        d,
    })
}

/// Fused attention as a candle op with a backward.
pub(crate) struct FusedAttention {
    plan: DropoutPlan,
    isa: Isa,
    /// Row log-sum-exp (base 2) saved by the forward for the backward.
    lse2: Saved<f32>,
}

impl FusedAttention {
    pub fn new(plan: DropoutPlan, isa: Isa) -> Self {
        Self {
            plan,
            isa,
            lse2: Saved::empty(),
        }
    }
}

/// Holds a read guard on a CPU tensor's storage.
fn read_cpu<'a>(t: &'a Tensor, name: &str) -> Result<(candle_core::StorageRef<'a>, &'a Layout)> {
    let (storage, layout) = t.storage_and_layout();
    if !matches!(&*storage, Storage::Cpu(_)) {
        bail!("fused attention backward: {name} is not on the CPU");
    }
    Ok((storage, layout))
}

fn as_cpu(s: &Storage) -> Result<&CpuStorage> {
    match s {
        Storage::Cpu(c) => Ok(c),
        _ => bail!("fused attention: tensor is not on the CPU"),
    }
}

impl candle_core::CustomOp3 for FusedAttention {
    fn name(&self) -> &'static str {
        "ndt-fused-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = dims_of(l1, l2, l3)?;
        let q = cpu_slice(s1, l1, "q")?;
        let k = cpu_slice(s2, l2, "k")?;
        let v = cpu_slice(s3, l3, "v")?;
        let fwd = forward(self.isa, dims, q, k, v, self.plan);
        self.lse2.store(fwd.lse2);
        let shape = Shape::from((dims.batch, dims.heads, dims.nq, dims.d));
        Ok((CpuStorage::F32(fwd.out), shape))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let lse2 = self.lse2.load("fused attention", "row statistics")?;
        let grad_res = grad_res.contiguous()?;
        let res = res.contiguous()?;
        let (sq, lq) = read_cpu(q, "q")?;
        let (sk, lk) = read_cpu(k, "k")?;
        let (sv, lv) = read_cpu(v, "v")?;
        let (so, lo) = read_cpu(&res, "output")?;
        let (sg, lg) = read_cpu(&grad_res, "output gradient")?;
        let dims = dims_of(lq, lk, lv)?;
        if lo.shape() != lq.shape()
            || lg.shape() != lq.shape()
            || lse2.len() != dims.batch * dims.heads * dims.nq
        {
            bail!(
                "fused attention backward: output or gradient shape does not match q {:?}",
                lq.dims()
            );
        }
        let inp = BwdInputs {
            q: cpu_slice(as_cpu(&sq)?, lq, "q")?,
            k: cpu_slice(as_cpu(&sk)?, lk, "k")?,
            v: cpu_slice(as_cpu(&sv)?, lv, "v")?,
            o: cpu_slice(as_cpu(&so)?, lo, "output")?,
            d_o: cpu_slice(as_cpu(&sg)?, lg, "output gradient")?,
            lse2: &lse2,
        };
        let g = backward(self.isa, dims, inp, self.plan);
        let dev = q.device();
        let Dims {
            batch,
            heads,
            nq,
            nk,
            d,
        } = dims;
        Ok((
            Some(Tensor::from_vec(g.dq, (batch, heads, nq, d), dev)?),
            Some(Tensor::from_vec(g.dk, (batch, heads, nk, d), dev)?),
            Some(Tensor::from_vec(g.dv, (batch, heads, nk, d), dev)?),
        ))
    }
}
