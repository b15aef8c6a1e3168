//! The eval-mode forward on the CPU without candle in the hot loop: packed-weight matrix
//! products with fused epilogues ([`gemm`]), the fused encoder layer ([`encoder`]) and the
//! NetVLAD head ([`vlad`]); [`PackedLinear`] exposes the matrix product on its own.

pub(crate) mod encoder;
pub(crate) mod gemm;
pub(crate) mod packed;
pub(crate) mod vlad;

use crate::NetError;
use gemm::{Epilogue, OutMap, PackedRhs, Threads};

/// A linear layer `y = act(x . W^T + b)` on the CPU with its weight packed once for the
/// kernels the network's eval forward uses (the same code as its 1x1 convolutions and
/// feed-forward layers: AVX-512, AVX2 + FMA or portable, see [`ndt_cpu`]). Plain slices in and
/// out: `x: [rows, in]`, `y: [rows, out]` row-major.
pub struct PackedLinear {
    rhs: PackedRhs,
    bias: Option<Vec<f32>>,
    relu: bool,
}

impl PackedLinear {
    /// Packs a torch-layout weight `[out, in]` row-major for the process's level
    /// ([`ndt_cpu::isa`]); `out` must be a multiple of 16.
    pub fn new(
        weight: &[f32],
        out: usize,
        inp: usize,
        bias: Option<&[f32]>,
        relu: bool,
    ) -> Result<Self, NetError> {
        Self::with_level(ndt_cpu::isa(), weight, out, inp, bias, relu)
    }

    /// [`Self::new`] for the kernels of `level`, which must run on this CPU.
    pub fn with_level(
        level: ndt_cpu::Isa,
        weight: &[f32],
        out: usize,
        inp: usize,
        bias: Option<&[f32]>,
        relu: bool,
    ) -> Result<Self, NetError> {
        if !level.supported() {
            return Err(NetError::InvalidInput(format!(
                "PackedLinear: this CPU does not run {level} kernels (up to {})",
                ndt_cpu::detected()
            )));
        }
        if out == 0 || inp == 0 || !out.is_multiple_of(16) || weight.len() != out * inp {
            return Err(NetError::InvalidInput(format!(
                "PackedLinear: weight of {} values for [{out}, {inp}] (out a positive multiple \
                 of 16)",
                weight.len()
            )));
        }
        if let Some(b) = bias
            && b.len() != out
        {
            return Err(NetError::InvalidInput(format!(
                "PackedLinear: bias of {} values for {out} outputs",
                b.len()
            )));
        }
        Ok(Self {
            rhs: PackedRhs::from_out_in_for(level, weight, out, inp, None),
            bias: bias.map(<[f32]>::to_vec),
            relu,
        })
    }

    /// The level whose kernels this layer runs.
    pub fn level(&self) -> ndt_cpu::Isa {
        self.rhs.isa()
    }

    /// `y = act(x . W^T + b)` for `x: [rows, in]`, parallel over blocks of rows.
    pub fn forward(&self, x: &[f32], rows: usize) -> Result<Vec<f32>, NetError> {
        let (k, n) = (self.rhs.k(), self.rhs.n());
        if x.len() != rows * k {
            return Err(NetError::InvalidInput(format!(
                "PackedLinear: input of {} values for [{rows}, {k}]",
                x.len()
            )));
        }
        let mut y = vec![0.0f32; rows * n];
        let epi = Epilogue {
            bias: self.bias.as_deref(),
            residual: None,
            relu: self.relu,
        };
        let map = OutMap::rows(rows, n);
        gemm::matmul(
            (x, rows, k),
            &self.rhs,
            epi,
            &mut y,
            &map,
            Threads::Parallel,
        );
        Ok(y)
    }
}

/// Rows per task of [`linear_max`]: the task's `[MAX_ROWS, out]` scratch product (256 KiB at
/// paper size) stays in L2 between the product and the max, and a cloud of 2000 cells makes 32
/// tasks, so two threads end together. 256 rows (a 1 MiB scratch, 8 tasks) took 3.2-4.1 ms at
/// paper size against 3.2-3.4 (AVX2 EPYC, 2 threads, alternated).
const MAX_ROWS: usize = 64;

/// `max over the n rows of each cloud of h . B` for `h: [batch * n, k]`: `[batch, B.n()]`,
/// the eval form of the T-Net's last convolution + max pool (blocks of rows go through a
/// scratch product that stays in L2; the `[batch * n, out]` product is never materialised).
pub(crate) fn linear_max(h: &[f32], batch: usize, n: usize, rhs: &PackedRhs) -> Vec<f32> {
    use rayon::prelude::*;
    let (k, out) = (rhs.k(), rhs.n());
    assert_eq!(h.len(), batch * n * k, "linear_max: input size");
    let mut pooled = vec![f32::NEG_INFINITY; batch * out];
    for (cloud, dst) in h.chunks_exact(n * k).zip(pooled.chunks_exact_mut(out)) {
        let parts: Vec<Vec<f32>> = cloud
            .par_chunks(MAX_ROWS * k)
            .map(|rows_h| {
                let rows = rows_h.len() / k;
                let mut prod = vec![0.0f32; rows * out];
                let map = OutMap::rows(rows, out);
                let epi = Epilogue::default();
                gemm::matmul(
                    (rows_h, rows, k),
                    rhs,
                    epi,
                    &mut prod,
                    &map,
                    Threads::Serial,
                );
                let mut m = vec![f32::NEG_INFINITY; out];
                for row in prod.chunks_exact(out) {
                    for (a, &b) in m.iter_mut().zip(row) {
                        *a = a.max(b);
                    }
                }
                m
            })
            .collect();
        // Max is exact, so the order of the parts does not matter.
        for p in &parts {
            for (a, &b) in dst.iter_mut().zip(p) {
                *a = a.max(b);
            }
        }
    }
    pooled
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_linear_matches_naive_and_rejects_bad_sizes() -> Result<(), NetError> {
        for level in ndt_cpu::runnable() {
            packed_linear_case(level)?;
        }
        eprintln!("PackedLinear checked on: {:?}", ndt_cpu::runnable());
        Ok(())
    }

    fn packed_linear_case(level: ndt_cpu::Isa) -> Result<(), NetError> {
        let (rows, inp, out) = (9, 7, 32);
        let w: Vec<f32> = (0..out * inp)
            .map(|i| ((i * 37) % 11) as f32 - 5.0)
            .collect();
        let b: Vec<f32> = (0..out).map(|i| i as f32 * 0.5 - 4.0).collect();
        let x: Vec<f32> = (0..rows * inp)
            .map(|i| ((i * 13) % 7) as f32 - 3.0)
            .collect();
        let lin = PackedLinear::with_level(level, &w, out, inp, Some(&b), true)?;
        assert_eq!(lin.level(), level);
        let y = lin.forward(&x, rows)?;
        for r in 0..rows {
            for c in 0..out {
                let s: f32 = (0..inp)
                    .map(|i| x[r * inp + i] * w[c * inp + i])
                    .sum::<f32>()
                    + b[c];
                // Small integers: exact in any summation order, fused or not.
                assert_eq!(y[r * out + c], s.max(0.0), "{level}: row {r} col {c}");
            }
        }
        assert!(PackedLinear::new(&w, 31, inp, None, false).is_err());
        assert!(PackedLinear::new(&w, out, inp, Some(&b[..3]), false).is_err());
        assert!(lin.forward(&x[1..], rows).is_err());
        Ok(())
    }

    /// The T-Net's eval conv3 + max pool against a naive f64 product and max, on every level
    /// (clouds of more rows than one task, so parts are merged).
    #[test]
    fn linear_max_matches_naive_on_every_level() {
        let (batch, n, k, out) = (2, MAX_ROWS + 37, 20, 48);
        let lcg = gemm::tests::lcg;
        let h = lcg(batch * n * k, 1);
        let w = lcg(out * k, 2); // [out, k]
        for level in ndt_cpu::runnable() {
            let rhs = PackedRhs::from_out_in_for(level, &w, out, k, None);
            let got = linear_max(&h, batch, n, &rhs);
            for b in 0..batch {
                for c in 0..out {
                    let want = (0..n)
                        .map(|r| {
                            (0..k)
                                .map(|i| h[(b * n + r) * k + i] as f64 * w[c * k + i] as f64)
                                .sum::<f64>()
                        })
                        .fold(f64::NEG_INFINITY, f64::max);
                    let g = got[b * out + c] as f64;
                    assert!(
                        (g - want).abs() < 1e-5,
                        "{level}: cloud {b} col {c}: {g} vs {want}"
                    );
                }
            }
        }
        eprintln!("linear_max checked on: {:?}", ndt_cpu::runnable());
    }
}
