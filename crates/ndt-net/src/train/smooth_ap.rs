//! Truncated Smooth-AP, as MinkLoc3Dv2 defines it (`method.md`, "Truncated Smooth-AP"): a smooth
//! average precision over the pairs of one batch, differentiable in candle.
//!
//! For a batch of `B` embeddings with pair masks `positives` (P, `i != j`) and `negatives` (N;
//! pairs in neither are ignored) and similarities `s_ij` ([`Similarity`]): each query `i` keeps
//! its `positives_per_query` most similar positives (top-k on the detached similarities). For a
//! kept positive `p` and any `z`, `D = s_iz - s_ip` and `G = sigmoid(D / tau)` (the exponent
//! clamped to `[-50, 50]`); `r_P = 1 + sum_{z in P(i), z != p} G`, `r_all = r_P + sum_{z in N(i)}
//! G'` (`G' = sigmoid((D + margin) / tau)`); `AP_i` is the mean of `r_P / r_all` over the kept
//! positives; queries without a positive are dropped; the loss is `1 - mean_i AP_i`.
//!
//! Memory is `[B, positives_per_query, B]` per intermediate (about 67 MB in f32 at B = 2048).

use candle_core::{D, DType, Result, Tensor};

/// How two embeddings' similarity is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Similarity {
    /// `s_ij = -||x_i - x_j||_2` (not squared; embeddings not normalised). MinkLoc3Dv2's default.
    #[default]
    Euclidean,
    /// `s_ij = x_i . x_j`.
    Cosine,
}

/// The loss's settings (MinkLoc3Dv2 defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmoothApConfig {
    /// Sigmoid temperature `tau1` (0.01).
    pub tau: f64,
    /// Positives kept per query, the most similar ones (4).
    pub positives_per_query: usize,
    /// The similarity (Euclidean).
    pub similarity: Similarity,
    /// Margin added to `D` in the negative sum (0: none).
    pub margin: f64,
}

impl Default for SmoothApConfig {
    fn default() -> Self {
        Self {
            tau: 0.01,
            positives_per_query: 4,
            similarity: Similarity::Euclidean,
            margin: 0.0,
        }
    }
}

/// The pair masks of a batch of `n` embeddings, row-major `[n, n]`: `positives[i * n + j]` and
/// `negatives[i * n + j]` (never both; the diagonal is neither).
#[derive(Debug, Clone, PartialEq)]
pub struct PairMasks {
    /// Embeddings in the batch.
    pub n: usize,
    /// `[n, n]` positives.
    pub positives: Vec<bool>,
    /// `[n, n]` negatives.
    pub negatives: Vec<bool>,
}

impl PairMasks {
    /// Checks the sizes and that no pair is both, and none is a self-pair.
    pub fn validate(&self) -> Result<()> {
        let nn = self.n * self.n;
        if self.positives.len() != nn || self.negatives.len() != nn {
            candle_core::bail!(
                "pair masks of {} and {} entries for {} embeddings (expected {nn})",
                self.positives.len(),
                self.negatives.len(),
                self.n
            );
        }
        for i in 0..self.n {
            for j in 0..self.n {
                let k = i * self.n + j;
                if self.positives[k] && self.negatives[k] {
                    candle_core::bail!("pair ({i}, {j}) is both a positive and a negative");
                }
                if i == j && (self.positives[k] || self.negatives[k]) {
                    candle_core::bail!("pair ({i}, {i}) pairs an embedding with itself");
                }
            }
        }
        Ok(())
    }
}

/// The similarity matrix `[B, B]` of `embeddings` `[B, dim]`.
fn similarities(x: &Tensor, similarity: Similarity) -> Result<Tensor> {
    let gram = x.matmul(&x.t()?)?;
    match similarity {
        Similarity::Cosine => Ok(gram),
        Similarity::Euclidean => {
            let sq = x.sqr()?.sum_keepdim(1)?; // [B, 1]
            let d2 = sq.broadcast_add(&sq.t()?)?.broadcast_sub(&(gram * 2.0)?)?;
            // Zero distances (the diagonal, which no mask selects) get no gradient, as
            // torch.cdist: below 1e-12 the floor is a constant.
            let floor = Tensor::full(1e-12, d2.shape(), d2.device())?.to_dtype(d2.dtype())?;
            d2.maximum(&floor)?.sqrt()?.neg()
        }
    }
}

/// `sigmoid(clamp(v, -50, 50))` from differentiable elementary ops.
fn clamped_sigmoid(v: &Tensor) -> Result<Tensor> {
    (v.clamp(-50.0, 50.0)?.neg()?.exp()? + 1.0)?.recip()
}

/// The truncated Smooth-AP loss (a scalar) of `embeddings` `[B, dim]` (f32 or f64) with the pair
/// masks `masks`. A batch without any query that has a positive is an error.
pub fn truncated_smooth_ap(
    embeddings: &Tensor,
    masks: &PairMasks,
    config: &SmoothApConfig,
) -> Result<Tensor> {
    let (b, _) = embeddings.dims2()?;
    if masks.n != b {
        candle_core::bail!("pair masks for {} embeddings, batch has {b}", masks.n);
    }
    masks.validate()?;
    if !(config.tau > 0.0 && config.tau.is_finite()) || config.positives_per_query == 0 {
        candle_core::bail!(
            "smooth-AP needs tau > 0 and positives_per_query >= 1 (got {} and {})",
            config.tau,
            config.positives_per_query
        );
    }
    let (dtype, device) = (embeddings.dtype(), embeddings.device());
    let k = config.positives_per_query;
    let s = similarities(embeddings, config.similarity)?;

    // The kept positives: per query the k most similar (detached values; ties to the lower index).
    let values: Vec<f64> = s.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let mut chosen = vec![0u32; b * k];
    let mut valid = vec![0f64; b * k];
    let mut query_valid = vec![0f64; b];
    for i in 0..b {
        let mut pos: Vec<usize> = (0..b).filter(|&j| masks.positives[i * b + j]).collect();
        pos.sort_by(|&x, &y| {
            values[i * b + y]
                .total_cmp(&values[i * b + x])
                .then(x.cmp(&y))
        });
        for (slot, &j) in pos.iter().take(k).enumerate() {
            chosen[i * k + slot] = j as u32;
            valid[i * k + slot] = 1.0;
        }
        if !pos.is_empty() {
            query_valid[i] = 1.0;
        }
    }
    let n_queries: f64 = query_valid.iter().sum();
    if n_queries == 0.0 {
        candle_core::bail!("smooth-AP: no query of the batch has a positive");
    }
    // Masks over z for each (query, kept positive): positives other than p, and negatives.
    let mut pos_z = vec![0f64; b * k * b];
    let mut neg_z = vec![0f64; b * k * b];
    for i in 0..b {
        for slot in 0..k {
            if valid[i * k + slot] == 0.0 {
                continue;
            }
            let p = chosen[i * k + slot] as usize;
            for z in 0..b {
                let at = (i * k + slot) * b + z;
                if masks.positives[i * b + z] && z != p {
                    pos_z[at] = 1.0;
                }
                if masks.negatives[i * b + z] {
                    neg_z[at] = 1.0;
                }
            }
        }
    }
    let tensor = |v: Vec<f64>, shape: &[usize]| -> Result<Tensor> {
        Tensor::from_vec(v, shape, device)?.to_dtype(dtype)
    };
    let chosen = Tensor::from_vec(chosen, (b, k), device)?;
    let valid = tensor(valid, &[b, k])?;
    let query_valid = tensor(query_valid, &[b])?;
    let pos_z = tensor(pos_z, &[b, k, b])?;
    let neg_z = tensor(neg_z, &[b, k, b])?;

    let s_p = s.gather(&chosen, 1)?; // [B, k]
    let diff = s.unsqueeze(1)?.broadcast_sub(&s_p.unsqueeze(2)?)?; // [B, k, B]: s_iz - s_ip
    let g = clamped_sigmoid(&(&diff / config.tau)?)?;
    let g_neg = if config.margin == 0.0 {
        g.clone()
    } else {
        clamped_sigmoid(&((&diff + config.margin)? / config.tau)?)?
    };
    let rank_pos = ((&g * &pos_z)?.sum(D::Minus1)? + 1.0)?; // [B, k]
    let rank_all = (&rank_pos + (&g_neg * &neg_z)?.sum(D::Minus1)?)?;
    let ratio = (rank_pos / rank_all)?;
    let kept = valid.sum(1)?.clamp(1.0, f64::INFINITY)?; // [B]
    let ap = ((ratio * &valid)?.sum(1)? / kept)?; // [B]
    let mean_ap = ((ap * query_valid)?.sum_all()? / n_queries)?;
    mean_ap.neg()? + 1.0
}
