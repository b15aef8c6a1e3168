//! Adam (torch semantics: L2 weight decay 0 by default, bias correction) and SGD with momentum,
//! written for many Vars: on the CPU one fused in-place pass per Var (parameter, gradient and
//! both moments touched once, chunks spread over rayon), elsewhere plain tensor ops.
//!
//! candle's own `AdamW` defaults to weight decay 0.01 and allocates ~10 tensors per Var per
//! step; its `SGD` has no momentum.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Layout, Shape, Tensor, Var};
use rayon::prelude::*;

use super::config::{OptimizerConfig, OptimizerKind};
use super::error::{Result, TrainError};

/// Elements per rayon task of the fused CPU update.
const CHUNK: usize = 1 << 15;

/// The optimiser state of one Var.
#[derive(Debug)]
enum Moments {
    /// CPU: moments in host memory, updated in place with the parameter.
    Host { m: Vec<f32>, v: Vec<f32> },
    /// Other devices: moments as tensors on the Var's device.
    Device { m: Tensor, v: Tensor },
}

#[derive(Debug)]
struct Param {
    name: String,
    var: Var,
    /// Optimiser steps this Var has taken (torch keeps one count per parameter).
    steps: u64,
    /// First moment (Adam) or momentum buffer (SGD); second moment (Adam only, empty for SGD).
    moments: Moments,
}

/// Named moment tensors and per-Var step counts: what a checkpoint stores of an optimiser.
pub type OptimizerState = (Vec<(String, Tensor)>, BTreeMap<String, u64>);

/// What one optimiser step did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StepReport {
    /// Vars updated.
    pub updated: usize,
    /// Vars that received no gradient (left unchanged), sorted.
    pub without_grad: Vec<String>,
}

/// Adam or SGD over a fixed, name-sorted list of f32 Vars.
#[derive(Debug)]
pub struct Optimizer {
    config: OptimizerConfig,
    params: Vec<Param>,
}

impl Optimizer {
    /// An optimiser over `vars` (any order: they are sorted by name). Moments start at zero.
    /// `fused_cpu`: use the fused in-place update for Vars on the CPU (false forces the tensor
    /// path, for tests).
    pub fn new(
        vars: Vec<(String, Var)>,
        config: &OptimizerConfig,
        fused_cpu: bool,
    ) -> Result<Self> {
        let mut vars = vars;
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let mut params = Vec::with_capacity(vars.len());
        for (name, var) in vars {
            if var.dtype() != DType::F32 {
                return Err(TrainError::Candle(candle_core::Error::Msg(format!(
                    "optimiser: Var {name} is {:?}, only f32 is supported",
                    var.dtype()
                ))));
            }
            let n = var.elem_count();
            let second = if config.kind == OptimizerKind::Adam {
                n
            } else {
                0
            };
            let moments = if fused_cpu && var.device().is_cpu() {
                Moments::Host {
                    m: vec![0.0; n],
                    v: vec![0.0; second],
                }
            } else {
                Moments::Device {
                    m: var.zeros_like()?,
                    v: Tensor::zeros(second, DType::F32, var.device())?,
                }
            };
            params.push(Param {
                name,
                var,
                steps: 0,
                moments,
            });
        }
        Ok(Self {
            config: config.clone(),
            params,
        })
    }

    /// Names of the optimised Vars, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.params.iter().map(|p| p.name.as_str()).collect()
    }

    /// One update with learning rate `lr` from the gradients of a backward pass.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<StepReport> {
        let mut report = StepReport::default();
        let cfg = self.config.clone();
        for p in &mut self.params {
            let Some(grad) = grads.get(p.var.as_tensor()) else {
                report.without_grad.push(p.name.clone());
                continue;
            };
            let grad = grad.contiguous()?;
            if grad.dims() != p.var.dims() {
                return Err(TrainError::Candle(candle_core::Error::Msg(format!(
                    "optimiser: gradient of {} is {:?}, Var is {:?}",
                    p.name,
                    grad.dims(),
                    p.var.dims()
                ))));
            }
            p.steps += 1;
            let h = Hyper::new(&cfg, lr, p.steps);
            match &mut p.moments {
                Moments::Host { m, v } => {
                    let op = FusedUpdate {
                        h,
                        m: Mutex::new(m.as_mut_slice()),
                        v: Mutex::new(v.as_mut_slice()),
                    };
                    p.var.as_tensor().inplace_op2(&grad, &op)?;
                }
                Moments::Device { m, v } => {
                    let (new_p, new_m, new_v) = tensor_update(&h, p.var.as_tensor(), &grad, m, v)?;
                    p.var.set(&new_p)?;
                    *m = new_m;
                    *v = new_v;
                }
            }
            report.updated += 1;
        }
        Ok(report)
    }

    /// The moments as named tensors (`optim.m.<var>`, and `optim.v.<var>` for Adam) and the
    /// per-Var step counts, for a checkpoint.
    pub fn state(&self) -> Result<OptimizerState> {
        let mut tensors = Vec::new();
        let mut steps = BTreeMap::new();
        for p in &self.params {
            let (m, v) = match &p.moments {
                Moments::Host { m, v } => (
                    Tensor::from_slice(m, p.var.shape(), &candle_core::Device::Cpu)?,
                    Tensor::from_slice(v, v.len(), &candle_core::Device::Cpu)?,
                ),
                Moments::Device { m, v } => (m.clone(), v.clone()),
            };
            tensors.push((format!("optim.m.{}", p.name), m));
            if self.config.kind == OptimizerKind::Adam {
                tensors.push((format!("optim.v.{}", p.name), v.reshape(p.var.shape())?));
            }
            steps.insert(p.name.clone(), p.steps);
        }
        Ok((tensors, steps))
    }

    /// Restores what [`Optimizer::state`] saved; every Var must be present.
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        steps: &BTreeMap<String, u64>,
    ) -> std::result::Result<(), String> {
        let adam = self.config.kind == OptimizerKind::Adam;
        for p in &mut self.params {
            let get = |slot: &str| -> std::result::Result<&Tensor, String> {
                let key = format!("optim.{slot}.{}", p.name);
                let t = tensors.get(&key).ok_or_else(|| format!("missing {key}"))?;
                if t.dims() != p.var.dims() {
                    return Err(format!(
                        "{key} is {:?}, Var is {:?}",
                        t.dims(),
                        p.var.dims()
                    ));
                }
                Ok(t)
            };
            let m = get("m")?;
            let v = if adam { Some(get("v")?) } else { None };
            p.steps = *steps
                .get(&p.name)
                .ok_or_else(|| format!("missing step count of {}", p.name))?;
            let err = |e: candle_core::Error| e.to_string();
            match &mut p.moments {
                Moments::Host { m: hm, v: hv } => {
                    *hm = m.flatten_all().and_then(|t| t.to_vec1()).map_err(err)?;
                    *hv = match v {
                        Some(v) => v.flatten_all().and_then(|t| t.to_vec1()).map_err(err)?,
                        None => Vec::new(),
                    };
                }
                Moments::Device { m: dm, v: dv } => {
                    *dm = m.to_device(p.var.device()).map_err(err)?;
                    if let Some(v) = v {
                        *dv = v
                            .flatten_all()
                            .and_then(|t| t.to_device(p.var.device()))
                            .map_err(err)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// The scalars of one update of one Var.
#[derive(Debug, Clone, Copy)]
struct Hyper {
    adam: bool,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    momentum: f64,
    weight_decay: f64,
    /// Adam: `lr / (1 - beta1^t)`.
    step_size: f64,
    /// Adam: `sqrt(1 - beta2^t)`.
    bias2_sqrt: f64,
}

impl Hyper {
    fn new(cfg: &OptimizerConfig, lr: f64, t: u64) -> Self {
        let t = t as i32;
        Self {
            adam: cfg.kind == OptimizerKind::Adam,
            lr,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            eps: cfg.eps,
            momentum: cfg.momentum,
            weight_decay: cfg.weight_decay,
            step_size: lr / (1.0 - cfg.beta1.powi(t)),
            bias2_sqrt: (1.0 - cfg.beta2.powi(t)).sqrt(),
        }
    }

    /// The update of one element, in the order of torch's single-tensor Adam / SGD.
    #[inline(always)]
    fn apply(&self, p: &mut f32, g: f32, m: &mut f32, v: Option<&mut f32>) {
        let g = if self.weight_decay != 0.0 {
            g + self.weight_decay as f32 * *p
        } else {
            g
        };
        match v {
            Some(v) if self.adam => {
                *m += (1.0 - self.beta1 as f32) * (g - *m);
                *v = *v * self.beta2 as f32 + (1.0 - self.beta2 as f32) * g * g;
                let denom = v.sqrt() / self.bias2_sqrt as f32 + self.eps as f32;
                *p -= self.step_size as f32 * (*m / denom);
            }
            _ => {
                *m = *m * self.momentum as f32 + g;
                *p -= self.lr as f32 * *m;
            }
        }
    }
}

/// The fused CPU update: the parameter is the in-place destination, the gradient the source.
struct FusedUpdate<'a> {
    h: Hyper,
    m: Mutex<&'a mut [f32]>,
    v: Mutex<&'a mut [f32]>,
}

impl candle_core::InplaceOp2 for FusedUpdate<'_> {
    fn name(&self) -> &'static str {
        "ndt-fused-optimizer-update"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (s1, s2) else {
            candle_core::bail!("fused optimiser update: only f32 is supported");
        };
        let (Some((p0, p1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
        else {
            candle_core::bail!("fused optimiser update: non-contiguous operands");
        };
        let (p, g) = (&mut p[p0..p1], &g[g0..g1]);
        let mut m = self
            .m
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        let mut v = self
            .v
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        if g.len() != p.len() || m.len() != p.len() {
            candle_core::bail!("fused optimiser update: length mismatch");
        }
        let h = self.h;
        if h.adam {
            if v.len() != p.len() {
                candle_core::bail!("fused optimiser update: second moment length mismatch");
            }
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .for_each(|(((p, g), m), v)| {
                    for i in 0..p.len() {
                        h.apply(&mut p[i], g[i], &mut m[i], Some(&mut v[i]));
                    }
                });
        } else {
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .zip(m.par_chunks_mut(CHUNK))
                .for_each(|((p, g), m)| {
                    for i in 0..p.len() {
                        h.apply(&mut p[i], g[i], &mut m[i], None);
                    }
                });
        }
        Ok(())
    }
}

/// The same update with tensor ops: returns (parameter, m, v).
fn tensor_update(
    h: &Hyper,
    p: &Tensor,
    g: &Tensor,
    m: &Tensor,
    v: &Tensor,
) -> Result<(Tensor, Tensor, Tensor)> {
    let g = if h.weight_decay != 0.0 {
        (g + (p * h.weight_decay)?)?
    } else {
        g.clone()
    };
    if h.adam {
        let shape: Shape = p.shape().clone();
        let v = v.reshape(&shape)?;
        let m = (m + ((&g - m)? * (1.0 - h.beta1))?)?;
        let v = ((v * h.beta2)? + (g.sqr()? * (1.0 - h.beta2))?)?;
        let denom = ((v.sqrt()? / h.bias2_sqrt)? + h.eps)?;
        let p = (p - ((&m / &denom)? * h.step_size)?)?;
        let v = v.flatten_all()?;
        Ok((p, m, v))
    } else {
        let m = ((m * h.momentum)? + g)?;
        let p = (p - (&m * h.lr)?)?;
        Ok((p, m, v.clone()))
    }
}
