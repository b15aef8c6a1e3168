//! The metric-learning losses as differentiable candle ops, on SQUARED Euclidean distances
//! (`method.md` section 4; official `loss/loss.py`):
//!
//! - `pos*` = max (hardest, official NDT) or min (nearest, PointNetVLAD) over the positives of
//!   `|q - pos_i|^2`;
//! - triplet term: `max_j [m1 + pos* - |q - neg_j|^2]_+` (lazy) or the sum over `j`;
//! - quadruplet adds `max_j [m2 + pos* - |other - neg_j|^2]_+`;
//! - each term averaged over the tuples of the batch (or over its non-zero tuples with
//!   `ignore_zero_loss`);
//! - batch-hard ([`batch_hard_loss`]): every cloud of the step with a positive and a negative
//!   in the batch is an anchor, `[m1 + pos* - min_neg |a - neg|^2]_+`, averaged over the
//!   anchors (or the non-zero ones);
//! - truncated Smooth-AP ([`super::truncated_smooth_ap`]) over the same relations.

use candle_core::{D, Result, Tensor};

use super::batch::PairRelations;
use super::config::{BatchConfig, LossConfig, LossKind, PositiveChoice};
use super::smooth_ap::truncated_smooth_ap;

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

/// A large squared distance that masks pairs out of a minimum.
const MASKED_SQ_DISTANCE: f64 = 1e12;

/// The batch-hard triplet loss of a step's descriptors `[n, dim]` whose pairs relate as
/// `relations` (see the module doc), a scalar; zero when no cloud has both a positive and a
/// negative in the batch.
pub fn batch_hard_loss(
    descriptors: &Tensor,
    relations: &PairRelations,
    cfg: &LossConfig,
) -> Result<Tensor> {
    let (n, _) = descriptors.dims2()?;
    if relations.n != n {
        candle_core::bail!("{n} descriptors but relations for {} clouds", relations.n);
    }
    let dev = descriptors.device();
    let mask = |want: i8| -> Result<Tensor> {
        let m: Vec<f32> = relations
            .labels
            .iter()
            .map(|&l| if l == want { 1.0 } else { 0.0 })
            .collect();
        Tensor::from_vec(m, (n, n), dev)?.to_dtype(descriptors.dtype())
    };
    let (pos, neg) = (mask(1)?, mask(-1)?);
    let valid: Vec<f32> = (0..n)
        .map(|i| {
            let row = &relations.labels[i * n..(i + 1) * n];
            f32::from(u8::from(row.contains(&1) && row.contains(&-1)))
        })
        .collect();
    let anchors = valid.iter().sum::<f32>();
    let valid = Tensor::from_vec(valid, n, dev)?.to_dtype(descriptors.dtype())?;
    // d[i, j] = |x_i - x_j|^2, exactly (no |a|^2 + |b|^2 - 2ab cancellation).
    let x = descriptors;
    let d = x
        .unsqueeze(1)?
        .broadcast_sub(&x.unsqueeze(0)?)?
        .sqr()?
        .sum(2)?; // [n, n]
    let masked_min =
        |m: &Tensor| -> Result<Tensor> { (&d + ((1.0 - m)? * MASKED_SQ_DISTANCE)?)?.min(1) };
    let positive = match cfg.positive {
        PositiveChoice::Hardest => (&d * &pos)?.max(1)?, // d >= 0: masked entries never win
        PositiveChoice::Nearest => masked_min(&pos)?,
    };
    let negative = masked_min(&neg)?;
    let per_anchor = ((positive - negative)? + cfg.margin_1)?
        .relu()?
        .mul(&valid)?; // [n]
    if anchors == 0.0 {
        return per_anchor.sum_all()?.affine(0.0, 0.0);
    }
    if cfg.ignore_zero_loss {
        let hard = per_anchor
            .gt(1e-16)?
            .to_dtype(per_anchor.dtype())?
            .sum_all()?;
        per_anchor.sum_all()?.broadcast_div(&(hard + 1e-16)?)
    } else {
        per_anchor.sum_all()? / f64::from(anchors)
    }
}

/// The configured tuple loss of a step's descriptors `[tuples * tuple_len, dim]`, a scalar.
/// In-batch losses need the step's relations: use [`step_loss`].
pub fn batch_loss(descriptors: &Tensor, batch: &BatchConfig, cfg: &LossConfig) -> Result<Tensor> {
    match cfg.kind {
        LossKind::Quadruplet => quadruplet_loss(&TupleDescriptors::split(descriptors, batch)?, cfg),
        LossKind::Triplet => triplet_loss(&TupleDescriptors::split(descriptors, batch)?, cfg),
        LossKind::BatchHard | LossKind::SmoothAp => candle_core::bail!(
            "the {:?} loss needs the relations between the step's clouds (step_loss)",
            cfg.kind
        ),
    }
}

/// The configured loss of a step: the tuple losses from the batch layout, in-batch losses from
/// `relations` (which they require).
pub fn step_loss(
    descriptors: &Tensor,
    relations: Option<&PairRelations>,
    batch: &BatchConfig,
    cfg: &LossConfig,
) -> Result<Tensor> {
    match (cfg.kind.in_batch(), relations) {
        (true, Some(r)) if cfg.kind == LossKind::SmoothAp => {
            truncated_smooth_ap(descriptors, &r.pair_masks(), &cfg.smooth_ap)
        }
        (true, Some(r)) => batch_hard_loss(descriptors, r, cfg),
        (true, None) => batch_loss(descriptors, batch, cfg),
        (false, _) => batch_loss(descriptors, batch, cfg),
    }
}
