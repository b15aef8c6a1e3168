//! Eval-only CPU matrix products `out = epilogue(x . B)` against a right-hand side `B: [k, n]`
//! packed once per forward into column panels, with the bias, residual and ReLU applied in
//! registers before the single store (no separate passes over the output).
//!
//! Layout of [`PackedRhs`]: column panels of [`panel_width`] columns (the last one may be
//! narrower, a multiple of 16); panel `p` starting at column `c0` with width `w` holds `B(kk, c0 + j)` at
//! `data[c0 * k + kk * w + j]`, so a micro-kernel reads `w` contiguous values per `kk`.
//!
//! Blocking: rows in blocks of [`MB`] (one rayon task each), `k` in steps of [`KC`] (partial
//! sums go through the output), register tiles with the left operand broadcast straight from
//! its rows (no packing of `x`).
//!
//! One kernel family for every instruction-set level ([`ndt_cpu::Isa`]): the tile code below is
//! generic Rust over `[f32; 16]` lanes (`ROWS` rows x `16 NV` columns, `FMA` selecting
//! `mul_add`), instantiated once per level inside a `#[target_feature]` entry, so LLVM maps the
//! lanes to the registers of that level:
//! - AVX-512: panels of 64 columns, tiles of 6 x 64 (24 of 32 zmm registers);
//! - AVX2 + FMA: panels of 16 columns, tiles of 6 x 16 (12 of 16 ymm registers);
//! - portable (baseline features: SSE2 on x86-64, NEON on aarch64): panels of 16, tiles of
//!   4 x 16, multiply-add fused only where the baseline target has it (aarch64).
//!
//! A weight is packed for one level ([`PackedRhs::isa`], the panel width differs) and every
//! product against it runs that level's kernel. A new level (e.g. explicit NEON) is one more
//! [`Level`] entry and one `#[target_feature]` function; nothing else changes.

use std::mem::MaybeUninit;

use rayon::prelude::*;

/// Rows per task.
pub(crate) const MB: usize = 48;
/// Rows per block of a [`Threads::Serial`] product: the block's `SERIAL_ROWS x KC` slice of `x`
/// (32 KiB) stays in L1 while it passes over every panel. One block of all the rows (256 in
/// the encoder's feed-forward tasks) read `x` from L2 on every panel and measured 3-5 % slower
/// on the whole paper-size forward (AVX2 EPYC); 32, 96 and 128 rows could not be told apart
/// from 64 in alternated runs.
const SERIAL_ROWS: usize = 64;
/// Depth of one pass over a panel (the `KC x panel_width` slice of the panel, at most 32 KiB,
/// stays in L1).
const KC: usize = 128;

pub(crate) use ndt_cpu::Isa;

/// Columns per packed panel for the kernels of `isa` (4 zmm vectors on AVX-512, one tile's
/// 16 columns otherwise).
pub(crate) fn panel_width(isa: Isa) -> usize {
    match isa {
        Isa::Avx512 => 64,
        Isa::Avx2 | Isa::Portable => 16,
    }
}

/// A vector of `len` values all written by `fill` (skips zeroing a buffer that is about to be
/// overwritten). Private: both callers' loops write every index of the slice exactly once
/// (panels partition it, `k` rows partition each panel, `width` columns each row).
fn filled(len: usize, fill: impl FnOnce(&mut [MaybeUninit<f32>])) -> Vec<f32> {
    let mut v: Vec<f32> = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: `fill` initialised all `len` elements (see above).
    unsafe { v.set_len(len) };
    v
}

/// Panics unless `n` is a positive multiple of 16 and `k` positive (a bug in the caller).
fn check_sizes(k: usize, n: usize) {
    assert!(
        n.is_multiple_of(16) && n > 0 && k > 0,
        "PackedRhs: n ({n}) must be a positive multiple of 16, k ({k}) positive"
    );
}

/// A right-hand side `B: [k, n]` (`n` a multiple of 16) packed into column panels for the
/// kernels of one [`Isa`].
pub(crate) struct PackedRhs {
    k: usize,
    n: usize,
    isa: Isa,
    data: Vec<f32>,
}

impl PackedRhs {
    /// Packs `B(kk, c) = get(kk, c)` for `isa`.
    fn pack(isa: Isa, k: usize, n: usize, get: impl Fn(usize, usize) -> f32 + Sync) -> Self {
        check_sizes(k, n);
        let nr = panel_width(isa);
        let data = filled(k * n, |data| {
            data.par_chunks_mut(nr * k)
                .enumerate()
                .for_each(|(p, panel)| {
                    let (c0, w) = (p * nr, panel.len() / k);
                    for (kk, row) in panel.chunks_exact_mut(w).enumerate() {
                        for (j, v) in row.iter_mut().enumerate() {
                            v.write(get(kk, c0 + j));
                        }
                    }
                })
        });
        Self { k, n, isa, data }
    }

    /// From a torch `Linear` / 1x1-conv weight `w: [n, k]` row-major (`B = w^T`), each output
    /// column `c` optionally scaled by `col_scale[c]` (a folded BatchNorm). A blocked
    /// transpose: 16 values of a weight row at a time into 16 panel rows. For the kernels of
    /// `isa` (which must run on this CPU).
    pub fn from_out_in_for(
        isa: Isa,
        w: &[f32],
        n: usize,
        k: usize,
        col_scale: Option<&[f32]>,
    ) -> Self {
        assert_eq!(w.len(), n * k, "PackedRhs::from_out_in: weight size");
        check_sizes(k, n);
        if let Some(s) = col_scale {
            assert_eq!(s.len(), n, "PackedRhs: scale size");
        }
        let nr = panel_width(isa);
        let data = filled(k * n, |data| {
            data.par_chunks_mut(nr * k)
                .enumerate()
                .for_each(|(p, panel)| {
                    let (c0, width) = (p * nr, panel.len() / k);
                    for kk0 in (0..k).step_by(16) {
                        let kn = 16.min(k - kk0);
                        for j in 0..width {
                            let c = c0 + j;
                            let sc = col_scale.map_or(1.0, |s| s[c]);
                            let src = &w[c * k + kk0..c * k + kk0 + kn];
                            for (t, &v) in src.iter().enumerate() {
                                panel[(kk0 + t) * width + j].write(v * sc);
                            }
                        }
                    }
                })
        });
        Self { k, n, isa, data }
    }

    /// From a matrix `b: [k, n]` row-major, each column `c` optionally scaled by `col_scale[c]`,
    /// for the kernels of `isa` (which must run on this CPU).
    pub fn from_in_out_for(
        isa: Isa,
        b: &[f32],
        k: usize,
        n: usize,
        col_scale: Option<&[f32]>,
    ) -> Self {
        assert_eq!(b.len(), n * k, "PackedRhs::from_in_out: matrix size");
        let s = col_scale.inspect(|s| assert_eq!(s.len(), n, "PackedRhs: scale size"));
        Self::pack(isa, k, n, |kk, c| b[kk * n + c] * s.map_or(1.0, |s| s[c]))
    }

    /// The level whose kernels this packing is for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Bytes held by the packed values.
    pub fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<f32>()
    }

    /// Rows of `B` (the inner dimension of the product).
    pub fn k(&self) -> usize {
        self.k
    }

    /// Columns of `B` (the output width).
    pub fn n(&self) -> usize {
        self.n
    }
}

/// Where output column group `g` (columns `16g..16g+16`) of row `r` goes:
/// `out[group_off[g] + r * row_stride ..][..16]`. Built only by the constructors below, which
/// map different `(row, group)` pairs to disjoint 16-value runs.
pub(crate) struct OutMap {
    group_off: Vec<usize>,
    row_stride: usize,
    len: usize,
}

impl OutMap {
    /// Plain row-major `[rows, n]`.
    pub fn rows(rows: usize, n: usize) -> Self {
        Self {
            group_off: (0..n / 16).map(|g| 16 * g).collect(),
            row_stride: n,
            len: rows * n,
        }
    }

    /// The `[rows, parts * heads * hd]` output of a fused q/k/v projection of `rows` sequence
    /// positions written as `[parts, heads, rows, hd]` (`hd` a multiple of 16), the layout the
    /// attention reads.
    pub fn heads(rows: usize, parts: usize, heads: usize, hd: usize) -> Self {
        assert!(hd.is_multiple_of(16), "OutMap::heads: head_dim {hd}");
        let n = parts * heads * hd;
        Self {
            group_off: (0..n / 16)
                .map(|g| {
                    let c = 16 * g;
                    let (ph, j) = (c / hd, c % hd); // ph = part * heads + head
                    ph * rows * hd + j
                })
                .collect(),
            row_stride: hd,
            len: rows * n,
        }
    }

    /// Offset of the last value written for `rows` rows, plus one.
    fn span(&self, rows: usize) -> usize {
        self.group_off.iter().max().map_or(0, |&g| g + 16)
            + rows.saturating_sub(1) * self.row_stride
    }
}

/// What is applied to `x . B` before the store.
#[derive(Clone, Copy, Default)]
pub(crate) struct Epilogue<'a> {
    /// `[n]`, added to every row.
    pub bias: Option<&'a [f32]>,
    /// `[m, n]` row-major (the same rows as `x`), added.
    pub residual: Option<&'a [f32]>,
    /// `max(0, .)` last.
    pub relu: bool,
}

/// A raw output pointer shared by the row-block tasks; each writes only its own rows.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: the tasks write disjoint rows (see `OutMap`), so sharing the pointer is race-free.
unsafe impl Send for OutPtr {}
// SAFETY: as above.
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// The pointer (a method, so closures capture the `Sync` wrapper, not the raw field).
    fn get(&self) -> *mut f32 {
        self.0
    }
}

/// Whether a product splits its rows over the rayon pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Threads {
    /// Blocks of [`MB`] rows as rayon tasks.
    Parallel,
    /// All rows on the calling thread, in blocks of [`SERIAL_ROWS`] (for callers that already
    /// run one task per block of rows).
    Serial,
}

/// `out = epilogue(x . B)` for `x: [m, k]` with row stride `x_rs`, with the kernels of the
/// level `rhs` was packed for. Panics (a bug in the caller, never user input) on inconsistent
/// sizes or a packing for a level this CPU lacks.
pub(crate) fn matmul(
    (x, m, x_rs): (&[f32], usize, usize),
    rhs: &PackedRhs,
    epi: Epilogue<'_>,
    out: &mut [f32],
    map: &OutMap,
    threads: Threads,
) {
    let (k, n) = (rhs.k, rhs.n);
    assert!(
        rhs.isa.supported(),
        "packed matmul: weights packed for {} on a CPU without it",
        rhs.isa
    );
    assert!(
        x_rs >= k && (m == 0 || x.len() >= (m - 1) * x_rs + k),
        "matmul: x too short"
    );
    assert_eq!(map.group_off.len(), n / 16, "matmul: map width");
    assert!(
        map.len <= out.len() && map.span(m) <= out.len(),
        "matmul: out too short"
    );
    if let Some(b) = epi.bias {
        assert_eq!(b.len(), n, "matmul: bias size");
    }
    if let Some(r) = epi.residual {
        assert!(r.len() >= m * n, "matmul: residual too short");
    }
    let ptr = OutPtr(out.as_mut_ptr());
    let task = |blk: usize| {
        let r0 = blk * MB;
        let rows = MB.min(m - r0);
        // SAFETY: bounds were checked above for all m rows; this task writes rows
        // [r0, r0 + rows) only, disjoint from every other task's (OutMap invariant); the
        // packing's level runs on this CPU (checked above).
        unsafe { block(&x[r0 * x_rs..], x_rs, rows, rhs, epi, r0, ptr.get(), map) }
    };
    if threads == Threads::Parallel {
        (0..m.div_ceil(MB)).into_par_iter().for_each(task);
    } else {
        // Blocks of SERIAL_ROWS rows one after the other on this thread.
        let mut r0 = 0;
        while r0 < m {
            let rows = SERIAL_ROWS.min(m - r0);
            // SAFETY: as above, for rows [r0, r0 + rows) of the m checked rows.
            unsafe { block(&x[r0 * x_rs..], x_rs, rows, rhs, epi, r0, ptr.get(), map) }
            r0 += rows;
        }
    }
}

/// One block of `rows` rows starting at global row `r0` (`x` starts at that row).
///
/// # Safety
/// `out` must be valid for the rows' offsets under `map`; the CPU must run `rhs.isa`.
#[allow(clippy::too_many_arguments)]
unsafe fn block(
    x: &[f32],
    x_rs: usize,
    rows: usize,
    rhs: &PackedRhs,
    epi: Epilogue<'_>,
    r0: usize,
    out: *mut f32,
    map: &OutMap,
) {
    let (k, n) = (rhs.k, rhs.n);
    let nr = panel_width(rhs.isa);
    let mut c0 = 0;
    while c0 < n {
        let w = nr.min(n - c0);
        let panel = &rhs.data[c0 * k..c0 * k + w * k];
        let groups = &map.group_off[c0 / 16..(c0 + w) / 16];
        let mut kb = 0;
        while kb < k {
            let kc = KC.min(k - kb);
            let pass = Pass {
                x: x[kb..].as_ptr(),
                x_rs,
                b: panel[kb * w..].as_ptr(),
                kc,
                first: kb == 0,
                last: kb + kc == k,
                bias: epi.bias.map(|b| b[c0..].as_ptr()),
                residual: epi.residual.map(|r| r[r0 * n + c0..].as_ptr()),
                res_rs: n,
                relu: epi.relu,
                out,
                row_stride: map.row_stride,
            };
            // SAFETY: forwarded from the caller; `x` holds `rows` rows of at least `k` values.
            unsafe { panel_pass(rhs.isa, &pass, rows, r0, groups) };
            kb += kc;
        }
        c0 += w;
    }
}

/// One `kc`-deep pass of a row block over one panel.
struct Pass {
    /// Row 0 of the block, column `kb`.
    x: *const f32,
    x_rs: usize,
    /// The panel at row `kb`, `w` values per row.
    b: *const f32,
    kc: usize,
    /// No partial sums yet (start from zero).
    first: bool,
    /// Apply the epilogue and store the final values.
    last: bool,
    /// Bias at the panel's first column.
    bias: Option<*const f32>,
    /// Residual at the block's first row and the panel's first column.
    residual: Option<*const f32>,
    res_rs: usize,
    relu: bool,
    out: *mut f32,
    row_stride: usize,
}

/// Dispatches one panel pass to the entry of `isa`.
///
/// # Safety
/// The CPU must run `isa`; the pointers of `p` must be valid for the pass.
unsafe fn panel_pass(isa: Isa, p: &Pass, rows: usize, r0: usize, groups: &[usize]) {
    // SAFETY: forwarded from the caller.
    unsafe {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => level::avx512(p, rows, r0, groups),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => level::avx2(p, rows, r0, groups),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx512 | Isa::Avx2 => unreachable!("x86-64 levels off x86-64"),
            Isa::Portable => level::portable(p, rows, r0, groups),
        }
    }
}

/// One `#[target_feature]` entry per level, each instantiating the generic [`tiles`] code.
mod level {
    use super::{Pass, tiles};

    use ndt_cpu::PORTABLE_FMA;

    /// AVX-512: panels of up to 4 vectors, tiles of 6 rows (24 zmm accumulators).
    ///
    /// # Safety
    /// The CPU must support AVX-512F/VL and FMA; the pointers of `p` must be valid.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,fma")]
    pub(super) unsafe fn avx512(p: &Pass, rows: usize, r0: usize, groups: &[usize]) {
        // SAFETY: forwarded.
        unsafe {
            match groups.len() {
                4 => tiles::<6, 4, true>(p, rows, r0, groups),
                3 => tiles::<6, 3, true>(p, rows, r0, groups),
                2 => tiles::<6, 2, true>(p, rows, r0, groups),
                1 => tiles::<6, 1, true>(p, rows, r0, groups),
                g => unreachable!("panel of {g} groups"),
            }
        }
    }

    /// AVX2 + FMA: panels of one 16-column group, tiles of 6 rows (12 ymm accumulators, two
    /// for the panel row, one broadcast).
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; the pointers of `p` must be valid.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn avx2(p: &Pass, rows: usize, r0: usize, groups: &[usize]) {
        debug_assert_eq!(groups.len(), 1);
        // SAFETY: forwarded.
        unsafe { tiles::<6, 1, true>(p, rows, r0, groups) }
    }

    /// Baseline features: panels of 16 columns, tiles of 4 rows (16 accumulators of four lanes
    /// on SSE2 / NEON).
    ///
    /// # Safety
    /// The pointers of `p` must be valid.
    pub(super) unsafe fn portable(p: &Pass, rows: usize, r0: usize, groups: &[usize]) {
        debug_assert_eq!(groups.len(), 1);
        // SAFETY: forwarded.
        unsafe { tiles::<4, 1, PORTABLE_FMA>(p, rows, r0, groups) }
    }
}

type V16 = [f32; 16];

/// One `ROWS x 16 NV` register tile: rows `r..r + ROWS` of the block.
///
/// # Safety
/// Every offset must be in bounds (the caller's checks).
#[inline(always)]
unsafe fn tile<const ROWS: usize, const NV: usize, const FMA: bool>(
    p: &Pass,
    r: usize,
    r_glob: usize,
    groups: &[usize],
) {
    // SAFETY: in bounds by the caller.
    unsafe {
        let w = 16 * NV;
        let dst = |rr: usize, v: usize| {
            p.out
                .add(groups[v] + (r_glob + rr) * p.row_stride)
                .cast::<V16>()
        };
        let mut acc = [[[0.0f32; 16]; NV]; ROWS];
        if !p.first {
            for (rr, row) in acc.iter_mut().enumerate() {
                for (v, a) in row.iter_mut().enumerate() {
                    *a = dst(rr, v).read_unaligned();
                }
            }
        }
        let mut xs = [p.x; ROWS];
        for (rr, x) in xs.iter_mut().enumerate() {
            *x = p.x.add((r + rr) * p.x_rs);
        }
        let mut bp = p.b;
        // Two steps of k per iteration (fewer loop and pointer updates per FMA).
        for _ in 0..p.kc / 2 {
            step::<ROWS, NV, FMA>(&mut acc, &xs, 0, bp);
            step::<ROWS, NV, FMA>(&mut acc, &xs, 1, bp.add(w));
            for x in xs.iter_mut() {
                *x = x.add(2);
            }
            bp = bp.add(2 * w);
        }
        if p.kc % 2 == 1 {
            step::<ROWS, NV, FMA>(&mut acc, &xs, 0, bp);
        }
        for (rr, row) in acc.iter().enumerate() {
            for (v, a) in row.iter().enumerate() {
                dst(rr, v).write_unaligned(*a);
            }
        }
        // The epilogue re-reads the tile from L1: done on `acc` in registers, LLVM keeps
        // a stack copy of the accumulators and stores it on every step of the k loop.
        if p.last && (p.bias.is_some() || p.residual.is_some() || p.relu) {
            for rr in 0..ROWS {
                for v in 0..NV {
                    epilogue(p, dst(rr, v), r + rr, v);
                }
            }
        }
    }
}

/// Bias, residual and ReLU of one stored output vector (block row `r`, vector `v` of the
/// panel).
///
/// # Safety
/// As [`tile`].
#[inline(always)]
unsafe fn epilogue(p: &Pass, dst: *mut V16, r: usize, v: usize) {
    // SAFETY: in bounds by the caller.
    unsafe {
        let mut a = dst.read_unaligned();
        if let Some(b) = p.bias {
            let bv = b.add(16 * v).cast::<V16>().read_unaligned();
            for (o, &y) in a.iter_mut().zip(&bv) {
                *o += y;
            }
        }
        if let Some(res) = p.residual {
            let rv = res
                .add(r * p.res_rs + 16 * v)
                .cast::<V16>()
                .read_unaligned();
            for (o, &y) in a.iter_mut().zip(&rv) {
                *o += y;
            }
        }
        if p.relu {
            for o in a.iter_mut() {
                *o = o.max(0.0);
            }
        }
        dst.write_unaligned(a);
    }
}

/// One step of k: `acc[rr] += x[rr][off] * b[..16 NV]` (fused where `FMA`).
///
/// # Safety
/// As [`tile`].
#[inline(always)]
unsafe fn step<const ROWS: usize, const NV: usize, const FMA: bool>(
    acc: &mut [[V16; NV]; ROWS],
    xs: &[*const f32; ROWS],
    off: usize,
    bp: *const f32,
) {
    // SAFETY: in bounds by the caller.
    unsafe {
        let mut b = [[0.0f32; 16]; NV];
        for (v, bv) in b.iter_mut().enumerate() {
            *bv = bp.add(16 * v).cast::<V16>().read_unaligned();
        }
        for (row, x) in acc.iter_mut().zip(xs) {
            let a = *x.add(off);
            for (av, bv) in row.iter_mut().zip(&b) {
                for (o, &y) in av.iter_mut().zip(bv) {
                    *o = if FMA { a.mul_add(y, *o) } else { *o + a * y };
                }
            }
        }
    }
}

/// All row tiles of one panel pass: `ROWS` rows at a time (6 or 4), then 4, 2, 1.
///
/// # Safety
/// As [`tile`].
#[inline(always)]
unsafe fn tiles<const ROWS: usize, const NV: usize, const FMA: bool>(
    p: &Pass,
    rows: usize,
    r0: usize,
    groups: &[usize],
) {
    // SAFETY: forwarded.
    unsafe {
        let mut r = 0;
        while r + ROWS <= rows {
            tile::<ROWS, NV, FMA>(p, r, r0 + r, groups);
            r += ROWS;
        }
        if ROWS > 4 && r + 4 <= rows {
            tile::<4, NV, FMA>(p, r, r0 + r, groups);
            r += 4;
        }
        if r + 2 <= rows {
            tile::<2, NV, FMA>(p, r, r0 + r, groups);
            r += 2;
        }
        if r < rows {
            tile::<1, NV, FMA>(p, r, r0 + r, groups);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// `n` deterministic values in `[-0.5, 0.5)` (an LCG).
    pub(crate) fn lcg(n: usize, seed: u64) -> Vec<f32> {
        let mut r = ndt_testkit::Lcg::from_state(seed);
        (0..n).map(|_| r.unit_f32() - 0.5).collect()
    }

    /// f64 reference of `epilogue(x . w^T)` for `w: [n, k]`.
    fn reference(
        x: &[f32],
        m: usize,
        x_rs: usize,
        w: &[f32],
        n: usize,
        k: usize,
        epi: Epilogue<'_>,
    ) -> Vec<f32> {
        let mut y = vec![0.0f32; m * n];
        for r in 0..m {
            for c in 0..n {
                let mut s: f64 = (0..k)
                    .map(|kk| x[r * x_rs + kk] as f64 * w[c * k + kk] as f64)
                    .sum();
                s += epi.bias.map_or(0.0, |b| b[c] as f64);
                s += epi.residual.map_or(0.0, |res| res[r * n + c] as f64);
                if epi.relu {
                    s = s.max(0.0);
                }
                y[r * n + c] = s as f32;
            }
        }
        y
    }

    #[test]
    fn packed_matmul_matches_f64_reference() {
        for isa in ndt_cpu::runnable() {
            check_against_reference(isa);
        }
        eprintln!("packed matmul checked on: {:?}", ndt_cpu::runnable());
    }

    fn check_against_reference(isa: Isa) {
        // Row counts around the block and tile sizes, widths with narrow last panels, depths
        // below, at and above KC.
        for (m, k, n) in [
            (1, 3, 16),
            (7, 12, 48),
            (50, 128, 64),
            (97, 300, 112),
            (13, 256, 80),
        ] {
            let x_rs = k + 5;
            let x = lcg(m * x_rs, 1);
            let w = lcg(n * k, 2);
            let bias = lcg(n, 3);
            let res = lcg(m * n, 4);
            let packed = PackedRhs::from_out_in_for(isa, &w, n, k, None);
            assert_eq!(packed.isa(), isa);
            for epi in [
                Epilogue::default(),
                Epilogue {
                    bias: Some(&bias),
                    residual: None,
                    relu: true,
                },
                Epilogue {
                    bias: Some(&bias),
                    residual: Some(&res),
                    relu: false,
                },
            ] {
                let want = reference(&x, m, x_rs, &w, n, k, epi);
                let mut got = vec![f32::NAN; m * n];
                let map = OutMap::rows(m, n);
                matmul(
                    (&x, m, x_rs),
                    &packed,
                    epi,
                    &mut got,
                    &map,
                    Threads::Parallel,
                );
                for (i, (&g, &e)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - e).abs() <= 1e-5 * (1.0 + e.abs()),
                        "{isa}: m {m} k {k} n {n} at {i}: {g} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn packing_from_in_out_and_scale_equals_from_out_in() {
        let (k, n) = (5, 32);
        let w = lcg(n * k, 7); // [n, k]
        let s = lcg(n, 8);
        let wt: Vec<f32> = (0..k * n).map(|i| w[(i % n) * k + i / n]).collect(); // [k, n]
        for isa in ndt_cpu::runnable() {
            let a = PackedRhs::from_out_in_for(isa, &w, n, k, Some(&s));
            let b = PackedRhs::from_in_out_for(isa, &wt, k, n, Some(&s));
            assert_eq!(a.data, b.data, "{isa}");
        }
    }

    #[test]
    fn head_map_writes_parts_heads_rows_hd() {
        for isa in ndt_cpu::runnable() {
            head_map_case(isa);
        }
    }

    fn head_map_case(isa: Isa) {
        // qkv of 3 rows, 2 heads of 16: column c = part * 32 + head * 16 + j.
        let (rows, parts, heads, hd) = (3, 3, 2, 16);
        let n = parts * heads * hd;
        let k = 4;
        let x = lcg(rows * k, 11);
        let w = lcg(n * k, 12);
        let packed = PackedRhs::from_out_in_for(isa, &w, n, k, None);
        let mut plain = vec![0.0f32; rows * n];
        let epi = Epilogue::default();
        let plain_map = OutMap::rows(rows, n);
        matmul(
            (&x, rows, k),
            &packed,
            epi,
            &mut plain,
            &plain_map,
            Threads::Serial,
        );
        let mut split = vec![f32::NAN; rows * n];
        let map = OutMap::heads(rows, parts, heads, hd);
        matmul(
            (&x, rows, k),
            &packed,
            epi,
            &mut split,
            &map,
            Threads::Parallel,
        );
        for r in 0..rows {
            for c in 0..n {
                let (ph, j) = (c / hd, c % hd);
                assert_eq!(split[(ph * rows + r) * hd + j], plain[r * n + c]);
            }
        }
    }
}
