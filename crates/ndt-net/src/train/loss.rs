//! The metric-learning losses as differentiable candle ops, on SQUARED Euclidean distances
//! (`method.md` section 4; official `loss/loss.py`):
//!
//! - `pos*` = max (hardest, official NDT) or min (nearest, PointNetVLAD) over the positives of
//!   `|q - pos_i|^2`;
//! - triplet term: `max_j [m1 + pos* - |q - neg_j|^2]_+` (lazy) or the sum over `j`;
//! - quadruplet adds `max_j [m2 + pos* - |other - neg_j|^2]_+`;
//! - each term averaged over the tuples of the batch (or over its non-zero tuples with
//!   `ignore_zero_loss`).

use candle_core::{D, Result, Tensor};

use super::config::{BatchConfig, LossConfig, LossKind, PositiveChoice};

/// The descriptors of a batch of tuples, split by role.
#[derive(Debug, Clone)]
pub struct TupleDescriptors {
    /// Queries `[tuples, 1, dim]`.
    pub query: Tensor,
    /// Positives `[tuples, positives, dim]`.
    pub positives: Tensor,
    /// Negatives `[tuples, negatives, dim]`.
    pub negatives: Tensor,
    /// Other negatives `[tuples, 1, dim]` (quadruplet loss only).
    pub other_negative: Option<Tensor>,
}

impl TupleDescriptors {
    /// Splits the descriptors of a step, `[tuples * tuple_len, dim]` in batch order (per tuple:
    /// query, positives, negatives, other negative), by role.
    pub fn split(descriptors: &Tensor, batch: &BatchConfig) -> Result<Self> {
        let (n, dim) = descriptors.dims2()?;
        let len = batch.tuple_len();
        if n % len != 0 {
            candle_core::bail!("{n} descriptors do not make tuples of {len} clouds");
        }
        let x = descriptors.reshape((n / len, len, dim))?;
        let (p, k) = (batch.positives_per_query, batch.negatives_per_query);
        Ok(Self {
            query: x.narrow(1, 0, 1)?,
            positives: x.narrow(1, 1, p)?,
            negatives: x.narrow(1, 1 + p, k)?,
            other_negative: if batch.other_negative {
                Some(x.narrow(1, 1 + p + k, 1)?)
            } else {
                None
            },
        })
    }
}

/// `|a - b_j|^2` for `a: [t, 1, d]`, `b: [t, k, d]` -> `[t, k]`.
fn sq_distances(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    b.broadcast_sub(a)?.sqr()?.sum(D::Minus1)
}

/// Reduces the per-tuple losses `[t]` to a scalar.
fn reduce(per_tuple: &Tensor, ignore_zero_loss: bool) -> Result<Tensor> {
    if ignore_zero_loss {
        let hard = per_tuple
            .gt(1e-16)?
            .to_dtype(per_tuple.dtype())?
            .sum_all()?;
        per_tuple.sum_all()?.broadcast_div(&(hard + 1e-16)?)
    } else {
        per_tuple.mean_all()
    }
}

/// One hinge term: `[margin + pos* - dist_j]_+` reduced over `j` (max if lazy, else sum) and
/// over tuples. `positive: [t, 1]`, `distances: [t, k]`.
fn hinge(positive: &Tensor, distances: &Tensor, margin: f64, cfg: &LossConfig) -> Result<Tensor> {
    let h = (positive.broadcast_sub(distances)? + margin)?.relu()?;
    let per_tuple = if cfg.lazy { h.max(1)? } else { h.sum(1)? };
    reduce(&per_tuple, cfg.ignore_zero_loss)
}

/// `pos*`: `[t, 1]`.
fn best_positive(t: &TupleDescriptors, cfg: &LossConfig) -> Result<Tensor> {
    let d = sq_distances(&t.query, &t.positives)?;
    match cfg.positive {
        PositiveChoice::Hardest => d.max_keepdim(1),
        PositiveChoice::Nearest => d.min_keepdim(1),
    }
}

/// The lazy (or summed) triplet loss, a scalar.
pub fn triplet_loss(t: &TupleDescriptors, cfg: &LossConfig) -> Result<Tensor> {
    let positive = best_positive(t, cfg)?;
    let d_neg = sq_distances(&t.query, &t.negatives)?;
    hinge(&positive, &d_neg, cfg.margin_1, cfg)
}

/// The lazy (or summed) quadruplet loss (paper eq. 8), a scalar.
pub fn quadruplet_loss(t: &TupleDescriptors, cfg: &LossConfig) -> Result<Tensor> {
    let Some(other) = &t.other_negative else {
        candle_core::bail!("the quadruplet loss needs the other negative");
    };
    let positive = best_positive(t, cfg)?;
    let d_neg = sq_distances(&t.query, &t.negatives)?;
    let d_other = sq_distances(other, &t.negatives)?;
    hinge(&positive, &d_neg, cfg.margin_1, cfg)? + hinge(&positive, &d_other, cfg.margin_2, cfg)?
}

/// The configured loss of a step's descriptors `[tuples * tuple_len, dim]`, a scalar.
pub fn batch_loss(descriptors: &Tensor, batch: &BatchConfig, cfg: &LossConfig) -> Result<Tensor> {
    let t = TupleDescriptors::split(descriptors, batch)?;
    match cfg.kind {
        LossKind::Quadruplet => quadruplet_loss(&t, cfg),
        LossKind::Triplet => triplet_loss(&t, cfg),
    }
}
