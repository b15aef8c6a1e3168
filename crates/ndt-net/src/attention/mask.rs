//! Dropout keep-mask of the attention probabilities, derived from a counter-based hash.
//!
//! The mask is never stored: element `(batch, head, row, col)` is kept iff
//! `cell_hash(row_key(seed, batch, head, row), col) >= threshold`, with
//! `threshold = round(p * 2^32)`. The forward pass, the backward pass and
//! [`reference_attention`](super::reference_attention) all evaluate the same function, so they
//! see the same mask bit for bit, and the backward regenerates it instead of keeping
//! `[batch, heads, seq, seq]` bits alive.

use candle_core::{Result, bail};

use super::AttentionDropout;

/// splitmix64 finaliser (Steele, Lea, Flood 2014): a bijective 64-bit mix.
#[inline]
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 32-bit key of one attention row: a chain of splitmix64 over `(seed, batch, head, row)`.
#[inline]
pub(crate) fn row_key(seed: u64, batch: usize, head: usize, row: usize) -> u32 {
    let k = splitmix64(seed);
    let k = splitmix64(k ^ batch as u64);
    let k = splitmix64(k ^ head as u64);
    let k = splitmix64(k ^ row as u64);
    (k >> 32) as u32
}

/// The 32-bit hash of column `col` of a row with key `row_key` (Wellons' "lowbias32" mix of
/// `row_key ^ col * golden`): pure 32-bit integer arithmetic, so it vectorises.
#[inline(always)]
pub(crate) fn cell_hash(row_key: u32, col: u32) -> u32 {
    let mut x = row_key ^ col.wrapping_mul(0x9E37_79B9);
    x ^= x >> 16;
    x = x.wrapping_mul(0x21F0_AAAD);
    x ^= x >> 15;
    x = x.wrapping_mul(0x735A_2D97);
    x ^ (x >> 15)
}

/// A validated dropout setting, as the kernels use it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct DropoutPlan {
    /// Whether any element can be dropped (`p > 0`).
    pub active: bool,
    /// Seed of the counter-based hash.
    pub seed: u64,
    /// Element dropped iff its hash is below this (`round(p * 2^32)`).
    pub threshold: u32,
    /// Scale of the kept probabilities, `1 / (1 - p)`.
    pub keep_scale: f32,
}

impl DropoutPlan {
    /// Checks `p` (must be finite, in `[0, 1)`) and derives the threshold and the scale.
    pub fn new(dropout: &AttentionDropout) -> Result<Self> {
        let p = dropout.p;
        if !(0.0..1.0).contains(&p) {
            bail!("attention dropout: p must be in [0, 1), got {p}");
        }
        let threshold = (f64::from(p) * 4_294_967_296.0)
            .round()
            .min(f64::from(u32::MAX)) as u32;
        Ok(Self {
            active: threshold > 0,
            seed: dropout.seed,
            threshold,
            keep_scale: if threshold > 0 { 1.0 / (1.0 - p) } else { 1.0 },
        })
    }

    /// Whether element `(batch, head, row, col)` is kept.
    #[inline]
    pub fn keeps(&self, batch: usize, head: usize, row: usize, col: usize) -> bool {
        !self.active
            || cell_hash(row_key(self.seed, batch, head, row), col as u32) >= self.threshold
    }

    /// The dense multiplier `keep ? 1/(1-p) : 0` of shape `[batch, heads, rows, cols]`,
    /// row-major (for the reference implementation only: it is `O(seq^2)` memory).
    pub fn dense_multiplier(
        &self,
        batch: usize,
        heads: usize,
        rows: usize,
        cols: usize,
    ) -> Vec<f32> {
        let mut out = Vec::with_capacity(batch * heads * rows * cols);
        for b in 0..batch {
            for h in 0..heads {
                for r in 0..rows {
                    let key = row_key(self.seed, b, h, r);
                    out.extend((0..cols).map(|c| {
                        if !self.active || cell_hash(key, c as u32) >= self.threshold {
                            self.keep_scale
                        } else {
                            0.0
                        }
                    }));
                }
            }
        }
        out
    }
}

/// Zeroes the dropped elements of one row of probabilities: `row[c]` is column `col0 + c`.
#[inline(always)]
pub(crate) fn apply_keep_mask(row: &mut [f32], row_key: u32, col0: usize, threshold: u32) {
    for (c, x) in row.iter_mut().enumerate() {
        let h = cell_hash(row_key, (col0 + c) as u32);
        *x = if h >= threshold { *x } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drop_rate_matches_p() -> Result<()> {
        let plan = DropoutPlan::new(&AttentionDropout { p: 0.25, seed: 7 })?;
        let m = plan.dense_multiplier(2, 3, 50, 200);
        let dropped = m.iter().filter(|&&x| x == 0.0).count() as f64 / m.len() as f64;
        assert!((dropped - 0.25).abs() < 0.01, "drop rate {dropped}");
        assert!(m.iter().all(|&x| x == 0.0 || (x - 1.0 / 0.75).abs() < 1e-7));
        Ok(())
    }

    #[test]
    fn p_out_of_range_is_an_error() {
        for p in [-0.1, 1.0, 1.5, f32::NAN] {
            assert!(
                DropoutPlan::new(&AttentionDropout { p, seed: 0 }).is_err(),
                "p = {p}"
            );
        }
    }

    #[test]
    fn masks_differ_between_seeds_and_heads() -> Result<()> {
        let a = DropoutPlan::new(&AttentionDropout { p: 0.5, seed: 1 })?;
        let b = DropoutPlan::new(&AttentionDropout { p: 0.5, seed: 2 })?;
        let ma = a.dense_multiplier(1, 2, 16, 16);
        let mb = b.dense_multiplier(1, 2, 16, 16);
        assert_ne!(ma, mb);
        assert_ne!(ma[..256], ma[256..]);
        Ok(())
    }
}
