//! Compute kernels of the fused attention: a packing-free register-tiled micro-GEMM (AVX-512
//! with runtime detection, and a portable fallback), a vectorisable `exp2`, and the row passes
//! of the online softmax.
//!
//! Every kernel is `#[inline(always)]` generic code or a `#[target_feature]` function, and the
//! per-block drivers in `forward`/`backward` are instantiated once per [`Isa`] inside a
//! `#[target_feature]` wrapper, so the element-wise passes are auto-vectorised for the ISA that
//! was detected at run time while the binary still runs on any x86-64 (or other) CPU.

/// Instruction set used by the kernels, chosen at run time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    /// AVX-512F micro-kernels (requires `head_dim % 16 == 0`).
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// AVX2 + FMA micro-kernels (6 x 16 register tiles; any `head_dim`).
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    /// Portable kernels, baseline target features.
    Portable,
}

impl Isa {
    /// The fastest kernels for head dimension `head_dim` at the process's level
    /// ([`ndt_cpu::isa`]: detected once, lowered by `NDT_ISA`).
    pub fn detect(head_dim: usize) -> Self {
        Self::for_level(ndt_cpu::isa(), head_dim)
    }

    /// The kernels of `level` (which must run on this CPU) for head dimension `head_dim`: the
    /// AVX-512 micro-kernels need `head_dim % 16 == 0`, else the AVX2 ones run.
    pub fn for_level(level: ndt_cpu::Isa, head_dim: usize) -> Self {
        match level {
            #[cfg(target_arch = "x86_64")]
            ndt_cpu::Isa::Avx512 if head_dim.is_multiple_of(16) => Isa::Avx512,
            #[cfg(target_arch = "x86_64")]
            ndt_cpu::Isa::Avx512 | ndt_cpu::Isa::Avx2 => Isa::Avx2Fma,
            _ => Isa::Portable,
        }
    }
}

/// Whether the portable kernels fuse multiply-adds ([`ndt_cpu::PORTABLE_FMA`]).
pub(crate) use ndt_cpu::PORTABLE_FMA;

/// Shape and strides of one micro-GEMM `out[m x n] (+)= lhs[m x k] * rhs[k x n]`.
///
/// `lhs(r, kk) = lhs[r * lhs_rs + kk * lhs_cs]` (so a transposed operand is just strides),
/// `rhs(kk, c) = rhs[kk * rhs_rs + c]`, `out(r, c) = out[r * out_rs + c]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GemmShape {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub lhs_rs: usize,
    pub lhs_cs: usize,
    pub rhs_rs: usize,
    pub out_rs: usize,
    /// `true`: `out += lhs * rhs`; `false`: `out = lhs * rhs`.
    pub accumulate: bool,
}

impl GemmShape {
    /// Panics (an internal bug, never user input) if a slice is too short for this shape.
    #[inline]
    fn check(&self, lhs: &[f32], rhs: &[f32], out: &[f32]) {
        if self.m == 0 || self.n == 0 {
            return;
        }
        assert!(
            (self.m - 1) * self.out_rs + self.n <= out.len(),
            "gemm: out too short"
        );
        if self.k > 0 {
            assert!(
                (self.m - 1) * self.lhs_rs + (self.k - 1) * self.lhs_cs < lhs.len(),
                "gemm: lhs too short"
            );
            assert!(
                (self.k - 1) * self.rhs_rs + self.n <= rhs.len(),
                "gemm: rhs too short"
            );
        }
    }
}

/// The kernels of one ISA.
pub(crate) trait Kernels {
    /// Whether the target has fused multiply-add (then `f32::mul_add` is one instruction).
    const FMA: bool;

    /// `out (+)= lhs * rhs` for the shape `g`.
    ///
    /// # Safety
    /// The CPU must support the ISA of the implementation.
    unsafe fn gemm(g: GemmShape, lhs: &[f32], rhs: &[f32], out: &mut [f32]);
}

/// AVX-512F micro-kernels.
#[cfg(target_arch = "x86_64")]
pub(crate) struct Avx512;

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx512 {
    const FMA: bool = true;

    #[inline(always)]
    unsafe fn gemm(g: GemmShape, lhs: &[f32], rhs: &[f32], out: &mut [f32]) {
        g.check(lhs, rhs, out);
        assert!(
            g.n.is_multiple_of(16),
            "avx512 gemm: n must be a multiple of 16"
        );
        // SAFETY: bounds checked above; the caller guarantees AVX-512F.
        unsafe { tiled::gemm_avx512(g, lhs.as_ptr(), rhs.as_ptr(), out.as_mut_ptr()) }
    }
}

/// AVX2 + FMA micro-kernels: the register-tiled code of [`tiled`] with 6 x 16 tiles (12 of the
/// 16 ymm registers); widths that are not a multiple of 16 take the portable loop.
#[cfg(target_arch = "x86_64")]
pub(crate) struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx2 {
    const FMA: bool = true;

    #[inline(always)]
    unsafe fn gemm(g: GemmShape, lhs: &[f32], rhs: &[f32], out: &mut [f32]) {
        if !g.n.is_multiple_of(16) {
            // SAFETY: the portable loop needs no feature (FMA is present: AVX2 level).
            return unsafe { Portable::<true>::gemm(g, lhs, rhs, out) };
        }
        g.check(lhs, rhs, out);
        // SAFETY: bounds checked above; the caller guarantees AVX2 + FMA.
        unsafe { tiled::gemm_avx2(g, lhs.as_ptr(), rhs.as_ptr(), out.as_mut_ptr()) }
    }
}

/// Portable kernels; `FMA` selects fused multiply-add (only fast where the target has it).
pub(crate) struct Portable<const FMA: bool>;

impl<const FMA: bool> Kernels for Portable<FMA> {
    const FMA: bool = FMA;

    #[inline(always)]
    unsafe fn gemm(g: GemmShape, lhs: &[f32], rhs: &[f32], out: &mut [f32]) {
        g.check(lhs, rhs, out);
        for r in 0..g.m {
            let o = &mut out[r * g.out_rs..r * g.out_rs + g.n];
            if !g.accumulate {
                o.fill(0.0);
            }
            for kk in 0..g.k {
                let a = lhs[r * g.lhs_rs + kk * g.lhs_cs];
                let b = &rhs[kk * g.rhs_rs..kk * g.rhs_rs + g.n];
                for (oc, &bc) in o.iter_mut().zip(b) {
                    *oc = if FMA {
                        a.mul_add(bc, *oc)
                    } else {
                        *oc + a * bc
                    };
                }
            }
        }
    }
}

/// Register-tiled micro-kernels written as portable Rust over `[f32; 16]` lanes, instantiated
/// in one `#[target_feature]` entry per level: under AVX-512 LLVM maps each `[f32; 16]` to one
/// zmm register, under AVX2 to two ymm registers, and `mul_add` to `vfmadd` (no `std::arch`
/// intrinsics).
#[cfg(target_arch = "x86_64")]
mod tiled {
    use super::GemmShape;

    /// One vector of 16 lanes.
    type V16 = [f32; 16];

    /// One `ROWS x (16 * NV)` register tile over the full `k` loop.
    ///
    /// # Safety
    /// Every offset below must be in bounds (checked by the caller).
    #[inline(always)]
    unsafe fn tile<const ROWS: usize, const NV: usize>(
        g: &GemmShape,
        lhs: *const f32,
        rhs: *const f32,
        out: *mut f32,
    ) {
        // SAFETY: the caller checked that every pointer offset below is in bounds.
        unsafe {
            let mut acc = [[[0.0f32; 16]; NV]; ROWS];
            if g.accumulate {
                for (r, row) in acc.iter_mut().enumerate() {
                    for (v, a) in row.iter_mut().enumerate() {
                        *a = out
                            .add(r * g.out_rs + 16 * v)
                            .cast::<V16>()
                            .read_unaligned();
                    }
                }
            }
            let mut lp = lhs;
            let mut rp = rhs;
            for _ in 0..g.k {
                let mut b = [[0.0f32; 16]; NV];
                for (v, bv) in b.iter_mut().enumerate() {
                    *bv = rp.add(16 * v).cast::<V16>().read_unaligned();
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let a = *lp.add(r * g.lhs_rs);
                    for (acc_v, bv) in row.iter_mut().zip(&b) {
                        for (x, &y) in acc_v.iter_mut().zip(bv) {
                            *x = a.mul_add(y, *x);
                        }
                    }
                }
                lp = lp.add(g.lhs_cs);
                rp = rp.add(g.rhs_rs);
            }
            for (r, row) in acc.iter().enumerate() {
                for (v, a) in row.iter().enumerate() {
                    out.add(r * g.out_rs + 16 * v)
                        .cast::<V16>()
                        .write_unaligned(*a);
                }
            }
        }
    }

    /// All row tiles of the column panel `[c, c + 16 * NV)`: tiles of `ROWS` rows, then the
    /// remaining rows in tiles of 8, 4, 2, 1.
    ///
    /// # Safety
    /// As [`tile`].
    #[inline(always)]
    unsafe fn panel<const ROWS: usize, const NV: usize>(
        g: &GemmShape,
        c: usize,
        lhs: *const f32,
        rhs: *const f32,
        out: *mut f32,
    ) {
        // SAFETY: in bounds by the caller's check (rows < m, columns < n).
        unsafe {
            let at = |r: usize| (lhs.add(r * g.lhs_rs), rhs.add(c), out.add(r * g.out_rs + c));
            let mut r = 0;
            while r + ROWS <= g.m {
                let (l, rh, o) = at(r);
                tile::<ROWS, NV>(g, l, rh, o);
                r += ROWS;
            }
            if ROWS > 8 && r + 8 <= g.m {
                let (l, rh, o) = at(r);
                tile::<8, NV>(g, l, rh, o);
                r += 8;
            }
            if ROWS > 4 && r + 4 <= g.m {
                let (l, rh, o) = at(r);
                tile::<4, NV>(g, l, rh, o);
                r += 4;
            }
            if r + 2 <= g.m {
                let (l, rh, o) = at(r);
                tile::<2, NV>(g, l, rh, o);
                r += 2;
            }
            if r < g.m {
                let (l, rh, o) = at(r);
                tile::<1, NV>(g, l, rh, o);
            }
        }
    }

    /// `out (+)= lhs * rhs`; `g.n` must be a multiple of 16 and the pointers in bounds.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; the pointers must be valid for the shape `g`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_avx2(g: GemmShape, lhs: *const f32, rhs: *const f32, out: *mut f32) {
        // SAFETY: forwarded from the caller.
        unsafe {
            // Tiles of 12 ymm accumulators (of 16), two registers for the rhs row, one
            // broadcast.
            let mut c = 0;
            while c + 16 <= g.n {
                panel::<6, 1>(&g, c, lhs, rhs, out);
                c += 16;
            }
        }
    }

    /// `out (+)= lhs * rhs`; `g.n` must be a multiple of 16 and the pointers in bounds.
    ///
    /// # Safety
    /// The CPU must support AVX-512F; the pointers must be valid for the shape `g`.
    #[target_feature(enable = "avx512f,avx512vl,fma")]
    pub(super) unsafe fn gemm_avx512(
        g: GemmShape,
        lhs: *const f32,
        rhs: *const f32,
        out: *mut f32,
    ) {
        // SAFETY: forwarded from the caller.
        unsafe {
            // Register tiles of 24 accumulators (of 32 zmm registers).
            let mut c = 0;
            if g.n.is_multiple_of(64) {
                while c < g.n {
                    panel::<6, 4>(&g, c, lhs, rhs, out);
                    c += 64;
                }
                return;
            }
            while c + 32 <= g.n {
                panel::<12, 2>(&g, c, lhs, rhs, out);
                c += 32;
            }
            if c + 16 <= g.n {
                panel::<8, 1>(&g, c, lhs, rhs, out);
            }
        }
    }
}

/// `2^x` in f32 for any `x` (clamped to `[-126, 126]`: results below `2^-126` are not needed
/// by a softmax whose maximum term is 1), relative error below 2e-7: round-to-nearest range
/// reduction `x = n + f`, `|f| <= 0.5`, `2^f ~ 1 + f P(f)` with `P` of degree 4 (the
/// relative-error minimax fit on `[-0.5, 0.5]` with the constant term held at 1, so
/// `exp2(0) == 1`; found with Lawson's iteration in numpy, f64 error 9.1e-8), exponent bits
/// for `2^n`. Five multiply-adds where a degree-7 Taylor form takes seven: the paper-size
/// attention measured 3-7 % faster on one AVX2 thread (the online softmax is about a sixth of
/// it). Branch-free, so loops over it vectorise.
/// `fma`: evaluate the polynomial with `mul_add` (a constant after inlining; only where the
/// target has FMA).
#[inline(always)]
pub(crate) fn exp2(x: f32, fma: bool) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer.
    // 1.3264727e-3, 9.671513e-3, 5.5507336e-2, 0.24022242, 0.69314700 (the fit, to the bit).
    const C: [f32; 5] = [
        f32::from_bits(0x3aad_dd0a),
        f32::from_bits(0x3c1e_7544),
        f32::from_bits(0x3d63_5ba9),
        f32::from_bits(0x3e75_fcde),
        f32::from_bits(0x3f31_7215),
    ];
    let x = x.clamp(-126.0, 126.0);
    let t = x + MAGIC;
    let n = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let f = x - (t - MAGIC);
    let madd = |a: f32, c: f32| if fma { a.mul_add(f, c) } else { a * f + c };
    let p = madd(madd(madd(madd(madd(C[0], C[1]), C[2]), C[3]), C[4]), 1.0);
    p * f32::from_bits(((n + 127) as u32) << 23)
}

/// Folds 16 lanes into one with a balanced tree of `op` (16 -> 8 -> 4 -> 2 -> 1), which
/// compiles to a few shuffles instead of a 16-long dependency chain.
#[inline(always)]
fn tree16(mut w: [f32; 16], op: impl Fn(f32, f32) -> f32) -> f32 {
    let mut half = 8;
    while half > 0 {
        for i in 0..half {
            w[i] = op(w[i], w[i + half]);
        }
        half /= 2;
    }
    w[0]
}

/// Maximum of a row (`-inf` when empty), 16 independent lanes so it vectorises.
#[inline(always)]
pub(crate) fn row_max(row: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; 16];
    let mut chunks = row.chunks_exact(16);
    for ch in &mut chunks {
        for (l, &x) in lanes.iter_mut().zip(ch) {
            *l = if x > *l { x } else { *l };
        }
    }
    for (l, &x) in lanes.iter_mut().zip(chunks.remainder()) {
        *l = if x > *l { x } else { *l };
    }
    tree16(lanes, |a, b| if b > a { b } else { a })
}

/// `row[c] = 2^(row[c] - shift)` in place; returns the sum of the new values.
#[inline(always)]
pub(crate) fn exp2_shift_sum(row: &mut [f32], shift: f32, fma: bool) -> f32 {
    let mut lanes = [0.0f32; 16];
    let mut chunks = row.chunks_exact_mut(16);
    for ch in &mut chunks {
        for (l, x) in lanes.iter_mut().zip(ch.iter_mut()) {
            let e = exp2(*x - shift, fma);
            *x = e;
            *l += e;
        }
    }
    for (l, x) in lanes.iter_mut().zip(chunks.into_remainder()) {
        let e = exp2(*x - shift, fma);
        *x = e;
        *l += e;
    }
    tree16(lanes, |a, b| a + b)
}

/// `row *= a`.
#[inline(always)]
pub(crate) fn scale_row(row: &mut [f32], a: f32) {
    for x in row {
        *x *= a;
    }
}

/// Rounds `x` up to a multiple of `m`.
#[inline]
pub(crate) fn round_up(x: usize, m: usize) -> usize {
    x.div_ceil(m) * m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp2_is_accurate() {
        let mut worst = 0.0f64;
        for fma in [false, true] {
            for i in -120_000..=20_000 {
                let x = i as f32 * 1e-3;
                let want = (x as f64).exp2();
                let got = exp2(x, fma) as f64;
                worst = worst.max((got - want).abs() / want);
            }
            assert_eq!(exp2(0.0, fma), 1.0);
            assert!(exp2(-1e30, fma) <= 2f32.powi(-125));
            assert!(exp2(f32::NEG_INFINITY, fma) <= 2f32.powi(-125));
            assert!(exp2(f32::NAN, fma).is_nan());
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
    }

    fn check_gemm<K: Kernels>(g: GemmShape) {
        let lhs: Vec<f32> = (0..(g.m * g.lhs_rs + g.k * g.lhs_cs + 1))
            .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let rhs: Vec<f32> = (0..(g.k * g.rhs_rs + g.n))
            .map(|i| ((i * 104_729) % 89) as f32 / 89.0 - 0.5)
            .collect();
        let init: Vec<f32> = (0..(g.m * g.out_rs)).map(|i| (i % 13) as f32).collect();
        let mut out = init.clone();
        // SAFETY: only called with an ISA that was detected.
        unsafe { K::gemm(g, &lhs, &rhs, &mut out) };
        for r in 0..g.m {
            for c in 0..g.n {
                let mut want = if g.accumulate {
                    init[r * g.out_rs + c] as f64
                } else {
                    0.0
                };
                for kk in 0..g.k {
                    want +=
                        lhs[r * g.lhs_rs + kk * g.lhs_cs] as f64 * rhs[kk * g.rhs_rs + c] as f64;
                }
                let got = out[r * g.out_rs + c] as f64;
                assert!(
                    (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                    "{r},{c}: {got} vs {want}"
                );
            }
        }
    }

    fn shapes() -> Vec<GemmShape> {
        let mut v = Vec::new();
        for (m, n, k) in [
            (1, 16, 1),
            (8, 32, 5),
            (13, 48, 17),
            (64, 64, 64),
            (9, 16, 0),
        ] {
            for accumulate in [false, true] {
                // Row-major lhs, and a transposed lhs (rs = 1).
                v.push(GemmShape {
                    m,
                    n,
                    k,
                    lhs_rs: k + 3,
                    lhs_cs: 1,
                    rhs_rs: n + 16,
                    out_rs: n + 5,
                    accumulate,
                });
                v.push(GemmShape {
                    m,
                    n,
                    k,
                    lhs_rs: 1,
                    lhs_cs: m + 2,
                    rhs_rs: n,
                    out_rs: n,
                    accumulate,
                });
            }
        }
        v
    }

    #[test]
    fn portable_gemm_matches_f64() {
        for g in shapes() {
            check_gemm::<Portable<false>>(g);
            check_gemm::<Portable<true>>(g);
        }
    }

    /// Every tiled kernel this CPU runs, against f64 (the portable ones always run above).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn tiled_gemms_match_f64_on_every_runnable_level() {
        let mut ran = vec!["portable"];
        let mut odd = shapes();
        for g in &mut odd {
            g.n += 3; // widths off the 16-grid take the AVX2 fallback loop
            g.rhs_rs += 3;
            g.out_rs += 3;
        }
        for level in ndt_cpu::runnable() {
            match level {
                ndt_cpu::Isa::Avx512 => {
                    for g in shapes() {
                        check_gemm::<Avx512>(g);
                    }
                    ran.push("avx512");
                }
                ndt_cpu::Isa::Avx2 => {
                    for g in shapes().into_iter().chain(odd.iter().copied()) {
                        check_gemm::<Avx2>(g);
                    }
                    ran.push("avx2");
                }
                ndt_cpu::Isa::Portable => {}
            }
        }
        eprintln!("attention micro-gemm checked on: {ran:?}");
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
    }
}
