//! Fused forward pass: per `(batch, head, block of BR_FORWARD query rows)` a rayon task streams
//! the keys and values in tiles of BC columns with an online softmax (running row maximum and
//! sum, base 2), so only a `[BR_FORWARD, BC]` score tile ever exists, never the `[seq, seq]`
//! matrix. The keys are packed once per call as `K^T` panels and the values (when the head
//! width is a multiple of 16) as 16-column panels, so both products read their right-hand
//! side in consecutive rows.

use rayon::prelude::*;

use super::kernels::{
    GemmShape, Isa, Kernels, PORTABLE_FMA, Portable, exp2, exp2_shift_sum, round_up, row_max,
    scale_row,
};
use super::mask::{DropoutPlan, apply_keep_mask, row_key};

/// Query rows per tile of the backward pass (a multiple of 8, the micro-kernel's row tile).
pub(crate) const BR: usize = 48;
/// Query rows per task of the forward pass (a multiple of 8). Twice the backward's: each task
/// streams one head's keys and values (1 MiB at paper size, more than L2) once, so larger
/// blocks halve that traffic; 96 measured 4-5 % faster than 48 on the AVX2 EPYC (paper size, 1
/// and 2 threads) and no faster at 144 or 192. A row's result does not depend on its block.
const BR_FORWARD: usize = 96;
/// Key columns per score tile (a multiple of [`COL_PAD`]).
pub(crate) const BC: usize = 256;
/// Keys per slice of the `P . V` product.
const PV_K: usize = 128;
/// Key columns are padded to a multiple of this in transposed copies.
pub(crate) const COL_PAD: usize = 32;
/// Query rows are padded to a multiple of this in scratch copies.
pub(crate) const ROW_PAD: usize = 8;

/// Sizes of one attention call: q `[batch, heads, nq, d]`, k and v `[batch, heads, nk, d]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Dims {
    pub batch: usize,
    pub heads: usize,
    pub nq: usize,
    pub nk: usize,
    pub d: usize,
}

impl Dims {
    /// `log2(e) / sqrt(d)`: scores in base-2 units.
    pub fn scale2(&self) -> f32 {
        std::f32::consts::LOG2_E / (self.d as f32).sqrt()
    }

    /// `1 / sqrt(d)`.
    pub fn scale(&self) -> f32 {
        1.0 / (self.d as f32).sqrt()
    }
}

/// Copies `cols` rows of a row-major `[rows, d]` matrix `x` starting at row `row0` into the
/// transposed `out`: `[d, cols_pad]`, whose padding columns must already be zero.
pub(crate) fn transpose_into(x: &[f32], d: usize, row0: usize, cols: usize, out: &mut [f32]) {
    let cols_pad = out.len() / d;
    for (j, row) in x[row0 * d..(row0 + cols) * d].chunks_exact(d).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            out[c * cols_pad + j] = v;
        }
    }
}

/// Keys per panel of the packed transposed keys.
const KEY_PANEL: usize = 64;
const _: () = assert!(BC.is_multiple_of(KEY_PANEL));

/// Packs the keys `k: [nk, d]` of one head as `K^T` in panels of [`KEY_PANEL`] keys: panel `p`
/// is `[d, KEY_PANEL]` at `out[p * d * KEY_PANEL..]` (zero past `nk`), so the score product
/// reads each panel sequentially.
fn pack_keys(k: &[f32], d: usize, out: &mut [f32]) {
    for (p, panel) in out.chunks_exact_mut(d * KEY_PANEL).enumerate() {
        for (j, row) in k
            .chunks_exact(d)
            .skip(p * KEY_PANEL)
            .take(KEY_PANEL)
            .enumerate()
        {
            for (c, &v) in row.iter().enumerate() {
                panel[c * KEY_PANEL + j] = v;
            }
        }
    }
}

/// Packs the values `v: [nk, d]` of one head (`d` a multiple of 16) into panels of 16
/// columns, `out[p * nk * 16 + j * 16 + c] = v[j * d + 16 p + c]`, so the `P . V` product
/// reads each panel's rows contiguously.
fn pack_value_panels(v: &[f32], d: usize, out: &mut [f32]) {
    let nk = v.len() / d;
    for (p, panel) in out.chunks_exact_mut(nk * 16).enumerate() {
        for (dst, row) in panel.chunks_exact_mut(16).zip(v.chunks_exact(d)) {
            dst.copy_from_slice(&row[16 * p..16 * p + 16]);
        }
    }
}

/// Output of the forward pass.
pub(crate) struct Forward {
    /// `[batch, heads, nq, d]`.
    pub out: Vec<f32>,
    /// Base-2 log-sum-exp of each score row, `[batch, heads, nq]` (for the backward).
    pub lse2: Vec<f32>,
}

/// One head's inputs.
#[derive(Clone, Copy)]
struct Head<'a> {
    /// `[nq, d]`.
    q: &'a [f32],
    /// `K^T` in panels of [`KEY_PANEL`] keys (see [`pack_keys`]).
    kt: &'a [f32],
    /// `[nk, d]`.
    v: &'a [f32],
    /// `V` in panels of 16 columns: panel `p` is `[nk, 16]` at `vp[p * nk * 16..]` (empty when
    /// `d` is not a multiple of 16).
    vp: &'a [f32],
    batch: usize,
    head: usize,
}

/// One task: a block of query rows of one head.
struct Block<'a> {
    dims: Dims,
    head: Head<'a>,
    row0: usize,
    plan: DropoutPlan,
}

/// The fused forward of contiguous `q`, `k`, `v`.
pub(crate) fn forward(
    isa: Isa,
    dims: Dims,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    plan: DropoutPlan,
) -> Forward {
    let Dims {
        batch,
        heads,
        nq,
        nk,
        d,
    } = dims;
    let bh = batch * heads;
    let mut out = vec![0.0f32; bh * nq * d];
    let mut lse2 = vec![0.0f32; bh * nq];
    if out.is_empty() {
        return Forward { out, lse2 };
    }
    let nk_pad = round_up(nk, KEY_PANEL);
    let mut kt = vec![0.0f32; bh * d * nk_pad];
    kt.par_chunks_mut(d * nk_pad)
        .zip(k.par_chunks(nk * d))
        .for_each(|(kt_h, k_h)| pack_keys(k_h, d, kt_h));
    // Value panels when the width allows (d a multiple of 16), else `P . V` reads `v` itself.
    let mut vp = vec![0.0f32; if d.is_multiple_of(16) { bh * nk * d } else { 0 }];
    if !vp.is_empty() {
        vp.par_chunks_mut(nk * d)
            .zip(v.par_chunks(nk * d))
            .for_each(|(vp_h, v_h)| pack_value_panels(v_h, d, vp_h));
    }
    out.par_chunks_mut(nq * d)
        .zip(lse2.par_chunks_mut(nq))
        .enumerate()
        .for_each(|(i, (out_h, lse_h))| {
            let head = Head {
                q: &q[i * nq * d..(i + 1) * nq * d],
                kt: &kt[i * d * nk_pad..(i + 1) * d * nk_pad],
                v: &v[i * nk * d..(i + 1) * nk * d],
                vp: vp.get(i * nk * d..(i + 1) * nk * d).unwrap_or_default(),
                batch: i / heads,
                head: i % heads,
            };
            out_h
                .par_chunks_mut(BR_FORWARD * d)
                .zip(lse_h.par_chunks_mut(BR_FORWARD))
                .enumerate()
                .for_each(|(blk, (out_b, lse_b))| {
                    let task = Block {
                        dims,
                        head,
                        row0: blk * BR_FORWARD,
                        plan,
                    };
                    run_block(isa, &task, out_b, lse_b);
                });
        });
    Forward { out, lse2 }
}

/// Dispatches one block to the kernels of `isa`.
fn run_block(isa: Isa, task: &Block<'_>, out: &mut [f32], lse2: &mut [f32]) {
    match isa {
        // SAFETY: `Isa::Avx512` / `Isa::Avx2Fma` are only chosen after run-time detection.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { block_avx512(task, out, lse2) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => unsafe { block_avx2(task, out, lse2) },
        // SAFETY: the baseline kernels need no CPU feature.
        Isa::Portable => unsafe { block::<Portable<PORTABLE_FMA>>(task, out, lse2) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
unsafe fn block_avx512(task: &Block<'_>, out: &mut [f32], lse2: &mut [f32]) {
    // SAFETY: AVX-512F is enabled for this function.
    unsafe { block::<super::kernels::Avx512>(task, out, lse2) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_avx2(task: &Block<'_>, out: &mut [f32], lse2: &mut [f32]) {
    // SAFETY: AVX2 and FMA are enabled for this function.
    unsafe { block::<super::kernels::Avx2>(task, out, lse2) }
}

/// Online-softmax attention of one block of query rows; `out`: `[br, d]`, `lse2`: `[br]`.
///
/// # Safety
/// The CPU must support the ISA of `K`.
#[inline(always)]
unsafe fn block<K: Kernels>(t: &Block<'_>, out: &mut [f32], lse2: &mut [f32]) {
    let Dims { nk, d, .. } = t.dims;
    let plan = t.plan;
    let br = lse2.len();
    let br_pad = round_up(br, ROW_PAD);
    let nk_pad = round_up(nk, COL_PAD);
    let stride = BC.min(nk_pad);
    let scale2 = t.dims.scale2();

    let mut qs = vec![0.0f32; br_pad * d];
    for (dst, &src) in qs.iter_mut().zip(&t.head.q[t.row0 * d..(t.row0 + br) * d]) {
        *dst = src * scale2;
    }
    let keys: Vec<u32> = if plan.active {
        (0..br)
            .map(|r| row_key(plan.seed, t.head.batch, t.head.head, t.row0 + r))
            .collect()
    } else {
        Vec::new()
    };
    let mut o_acc = vec![0.0f32; br_pad * d];
    let mut s = vec![0.0f32; br_pad * stride];
    let mut m = vec![f32::NEG_INFINITY; br];
    let mut l = vec![0.0f32; br];
    let mut m_new = vec![0.0f32; br];
    let mut alpha = vec![0.0f32; br];

    let mut j0 = 0;
    while j0 < nk {
        let bc = BC.min(nk - j0);
        let bc_pad = round_up(bc, COL_PAD);
        // Scores one key panel at a time (j0 is a multiple of KEY_PANEL).
        let mut c = 0;
        while c < bc_pad {
            let scores = GemmShape {
                m: br_pad,
                n: KEY_PANEL.min(bc_pad - c),
                k: d,
                lhs_rs: d,
                lhs_cs: 1,
                rhs_rs: KEY_PANEL,
                out_rs: stride,
                accumulate: false,
            };
            let panel = &t.head.kt[(j0 + c) / KEY_PANEL * d * KEY_PANEL..];
            // SAFETY: forwarded from the caller (ISA support).
            unsafe { K::gemm(scores, &qs, panel, &mut s[c..]) };
            c += KEY_PANEL;
        }
        // Row maxima first, then every row's rescale factor in one loop that vectorises over
        // rows (a scalar exp2 per row would be a long dependency chain).
        for r in 0..br {
            m_new[r] = m[r].max(row_max(&s[r * stride..r * stride + bc]));
        }
        for ((a, &mo), &mn) in alpha.iter_mut().zip(&m).zip(&m_new) {
            *a = exp2(mo - mn, K::FMA);
        }
        for r in 0..br {
            let row = &mut s[r * stride..r * stride + bc];
            let sum = exp2_shift_sum(row, m_new[r], K::FMA);
            l[r] = l[r] * alpha[r] + sum;
            if plan.active {
                apply_keep_mask(row, keys[r], j0, plan.threshold);
            }
            if alpha[r] != 1.0 {
                scale_row(&mut o_acc[r * d..(r + 1) * d], alpha[r]);
            }
        }
        m.copy_from_slice(&m_new);
        // P . V in slices of PV_K keys, so each slice of V stays in L1 while every row tile of
        // the block passes over it. With value panels, one product per panel of 16 columns:
        // its PV_K x 16 slice is 8 KiB of consecutive rows, where the rows of `v` itself (d
        // values apart, 256 B at paper size) fall in a quarter of the L1 sets. Same sums in
        // the same order either way.
        let mut c = 0;
        while c < bc {
            let kc = PV_K.min(bc - c);
            let panel_pv = GemmShape {
                m: br_pad,
                n: 16,
                k: kc,
                lhs_rs: stride,
                lhs_cs: 1,
                rhs_rs: 16,
                out_rs: d,
                accumulate: true,
            };
            if t.head.vp.is_empty() {
                let pv = GemmShape {
                    n: d,
                    rhs_rs: d,
                    ..panel_pv
                };
                // SAFETY: as above.
                unsafe { K::gemm(pv, &s[c..], &t.head.v[(j0 + c) * d..], &mut o_acc) };
            } else {
                for p in 0..d / 16 {
                    let panel = &t.head.vp[(p * nk + j0 + c) * 16..];
                    // SAFETY: as above.
                    unsafe { K::gemm(panel_pv, &s[c..], panel, &mut o_acc[16 * p..]) };
                }
            }
            c += kc;
        }
        j0 += bc;
    }
    for r in 0..br {
        let inv = plan.keep_scale / l[r];
        for (o, &a) in out[r * d..(r + 1) * d]
            .iter_mut()
            .zip(&o_acc[r * d..(r + 1) * d])
        {
            *o = a * inv;
        }
        lse2[r] = m[r] + l[r].log2();
    }
}
