//! The integer dot-product kernels of the screen, one per instruction-set level: a tile of `R`
//! quantised queries against one group of 16 quantised rows ([`crate::quant`] layout),
//! `acc[i][r] = sum_d x~_rd q~_id`, exact in `i32`.
//!
//! - AVX2 + FMA: per 2-dim block, two sign-extending loads of 16 row codes to i16
//!   (`vpmovsxbw`: rows 0-7, 8-15; shared by the tile's queries), one broadcast of the query's
//!   two i16 codes, `vpmaddwd` (16 multiply-adds) and `vpaddd` per register.
//! - AVX-512 (F/VL/DQ/BW): the same on one 512-bit register per block (16 rows), 8 queries a tile.
//! - Portable: the same sums in plain integer Rust (auto-vectorised for the baseline target).
//!
//! All three give identical sums, so the candidates of the screen do not depend on the level.
//! Which kernel runs is decided by [`Kernel::for_isa`] from [`ndt_cpu::isa`].

use crate::quant::{Block, GROUP, LANE_DIMS};

/// The sums of one query against one group, aligned so the epilogue reloads exactly what the
/// kernel stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C, align(64))]
pub(crate) struct Acc(pub(crate) [i32; GROUP]);

/// A kernel family (one per instruction-set level this target compiles).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// Baseline target features.
    Portable,
    /// x86-64 AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// x86-64 AVX-512 F/VL/DQ/BW.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Kernel {
    /// The kernels of `level` (which must run on this CPU).
    pub(crate) fn for_isa(level: ndt_cpu::Isa) -> Self {
        match level {
            #[cfg(target_arch = "x86_64")]
            ndt_cpu::Isa::Avx512 => Kernel::Avx512,
            #[cfg(target_arch = "x86_64")]
            ndt_cpu::Isa::Avx2 => Kernel::Avx2,
            _ => Kernel::Portable,
        }
    }

    /// The kernels of the process's level ([`ndt_cpu::isa`]).
    pub(crate) fn detect() -> Self {
        Self::for_isa(ndt_cpu::isa())
    }
}

/// Dot products of `R` queries with one group.
pub(crate) trait Dots {
    /// Queries per register tile.
    const MR: usize;

    /// `out[i][r] = sum_c sum_j x[c].0[2 r + j] * q[i][2 c + j]` over the `x.len()` blocks.
    ///
    /// # Safety
    /// The CPU must run the implementation's level; every `q[i]` has `2 * x.len()` codes.
    unsafe fn dots<const R: usize>(x: &[Block], q: [&[i16]; R], out: &mut [Acc; R]);
}

/// Plain integer Rust.
pub(crate) struct Portable;

impl Dots for Portable {
    const MR: usize = 4;

    #[inline(always)]
    unsafe fn dots<const R: usize>(x: &[Block], q: [&[i16]; R], out: &mut [Acc; R]) {
        let mut acc = [[0i32; GROUP]; R];
        for (c, b) in x.iter().enumerate() {
            for (a, qi) in acc.iter_mut().zip(q) {
                let (q0, q1) = (qi[c * LANE_DIMS] as i32, qi[c * LANE_DIMS + 1] as i32);
                for (r, ar) in a.iter_mut().enumerate() {
                    *ar += b.0[2 * r] as i32 * q0 + b.0[2 * r + 1] as i32 * q1;
                }
            }
        }
        for (o, a) in out.iter_mut().zip(acc) {
            o.0 = a;
        }
    }
}

/// AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
pub(crate) struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Dots for Avx2 {
    const MR: usize = 6;

    #[inline(always)]
    unsafe fn dots<const R: usize>(x: &[Block], q: [&[i16]; R], out: &mut [Acc; R]) {
        // SAFETY: the caller guarantees AVX2 and the code lengths.
        unsafe { x86::dots_avx2(x, q, out) }
    }
}

/// AVX-512 F/VL/DQ/BW.
#[cfg(target_arch = "x86_64")]
pub(crate) struct Avx512;

#[cfg(target_arch = "x86_64")]
impl Dots for Avx512 {
    const MR: usize = 8;

    #[inline(always)]
    unsafe fn dots<const R: usize>(x: &[Block], q: [&[i16]; R], out: &mut [Acc; R]) {
        // SAFETY: the caller guarantees AVX-512 and the code lengths.
        unsafe { x86::dots_avx512(x, q, out) }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::Acc;
    use crate::quant::{Block, LANE_DIMS};

    /// The 2 codes of query `q` at block `c` as one 32-bit lane.
    ///
    /// # Safety
    /// `q` has at least `2 (c + 1)` codes.
    #[inline(always)]
    unsafe fn lane(q: &[i16], c: usize) -> i32 {
        debug_assert!(q.len() >= (c + 1) * LANE_DIMS);
        // SAFETY: in bounds by the caller's contract; unaligned read of 4 bytes.
        unsafe { (q.as_ptr().add(c * LANE_DIMS) as *const i32).read_unaligned() }
    }

    /// # Safety
    /// AVX2 must be available; every `q[i]` has `2 * x.len()` codes.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn dots_avx2<const R: usize>(
        x: &[Block],
        q: [&[i16]; R],
        out: &mut [Acc; R],
    ) {
        let mut lo = [_mm256_setzero_si256(); R];
        let mut hi = [_mm256_setzero_si256(); R];
        for (c, b) in x.iter().enumerate() {
            let p = b.0.as_ptr() as *const __m128i;
            // SAFETY: a block is 32 bytes, 32-byte aligned: two 16-byte loads.
            let (x0, x1) = unsafe {
                (
                    _mm256_cvtepi8_epi16(_mm_load_si128(p)),
                    _mm256_cvtepi8_epi16(_mm_load_si128(p.add(1))),
                )
            };
            for i in 0..R {
                // SAFETY: `q[i]` has `2 * x.len()` codes.
                let qb = _mm256_set1_epi32(unsafe { lane(q[i], c) });
                lo[i] = _mm256_add_epi32(lo[i], _mm256_madd_epi16(x0, qb));
                hi[i] = _mm256_add_epi32(hi[i], _mm256_madd_epi16(x1, qb));
            }
        }
        for i in 0..R {
            let p = out[i].0.as_mut_ptr() as *mut __m256i;
            // SAFETY: `out[i]` holds 16 i32, 64-byte aligned = two aligned 256-bit stores.
            unsafe {
                _mm256_store_si256(p, lo[i]);
                _mm256_store_si256(p.add(1), hi[i]);
            }
        }
    }

    /// # Safety
    /// AVX-512 F/BW must be available; every `q[i]` has `2 * x.len()` codes.
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma,bmi2")]
    #[inline]
    pub(super) unsafe fn dots_avx512<const R: usize>(
        x: &[Block],
        q: [&[i16]; R],
        out: &mut [Acc; R],
    ) {
        let mut acc = [_mm512_setzero_si512(); R];
        for (c, b) in x.iter().enumerate() {
            // SAFETY: a block is 32 bytes, 32-byte aligned.
            let xv =
                _mm512_cvtepi8_epi16(unsafe { _mm256_load_si256(b.0.as_ptr() as *const __m256i) });
            for i in 0..R {
                // SAFETY: `q[i]` has `2 * x.len()` codes.
                let qb = _mm512_set1_epi32(unsafe { lane(q[i], c) });
                acc[i] = _mm512_add_epi32(acc[i], _mm512_madd_epi16(xv, qb));
            }
        }
        for i in 0..R {
            // SAFETY: `out[i]` holds 16 i32, 64-byte aligned = one aligned 512-bit store.
            unsafe { _mm512_store_si512(out[i].0.as_mut_ptr() as *mut __m512i, acc[i]) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Extreme codes (127 x -B and -127 x -B everywhere: the largest sums) and random ones
    /// agree with a plain i64 sum on every level this CPU runs.
    #[test]
    fn every_level_gives_the_exact_sums() {
        let chunks = 129;
        let b = (i32::MAX / (127 * 2 * chunks as i32)).min(i16::MAX as i32) as i16;
        let mut r = ndt_testkit::Lcg::from_state(9);
        let mut next = || (r.next_u64() >> 33) as u32;
        let mut cases: Vec<(Vec<Block>, Vec<Vec<i16>>)> = vec![
            (
                vec![Block([127; 32]); chunks],
                vec![vec![-b; chunks * 2]; 8],
            ),
            (
                vec![Block([-127; 32]); chunks],
                vec![vec![-b; chunks * 2]; 8],
            ),
        ];
        let x: Vec<Block> = (0..chunks)
            .map(|_| Block(std::array::from_fn(|_| ((next() % 255) as i32 - 127) as i8)))
            .collect();
        let q: Vec<Vec<i16>> = (0..8)
            .map(|_| {
                (0..chunks * 2)
                    .map(|_| ((next() % (2 * b as u32 + 1)) as i32 - b as i32) as i16)
                    .collect()
            })
            .collect();
        cases.push((x, q));
        let mut ran = Vec::new();
        for level in ndt_cpu::runnable() {
            let kernel = Kernel::for_isa(level);
            for (x, q) in &cases {
                let want: Vec<[i64; GROUP]> = q
                    .iter()
                    .map(|qi| {
                        std::array::from_fn(|r| {
                            (0..chunks * 2)
                                .map(|d| x[d / 2].0[r * 2 + d % 2] as i64 * qi[d] as i64)
                                .sum()
                        })
                    })
                    .collect();
                let tile: [&[i16]; 8] = std::array::from_fn(|i| q[i].as_slice());
                let one: [&[i16]; 1] = [q[3].as_slice()];
                let mut got8 = [Acc([0; GROUP]); 8];
                let mut got1 = [Acc([0; GROUP]); 1];
                // SAFETY: `level` is runnable here; every query has `2 * chunks` codes.
                unsafe {
                    match kernel {
                        Kernel::Portable => {
                            Portable::dots(x, tile, &mut got8);
                            Portable::dots(x, one, &mut got1);
                        }
                        #[cfg(target_arch = "x86_64")]
                        Kernel::Avx2 => {
                            Avx2::dots(x, tile, &mut got8);
                            Avx2::dots(x, one, &mut got1);
                        }
                        #[cfg(target_arch = "x86_64")]
                        Kernel::Avx512 => {
                            Avx512::dots(x, tile, &mut got8);
                            Avx512::dots(x, one, &mut got1);
                        }
                    }
                }
                for i in 0..8 {
                    let g: Vec<i64> = got8[i].0.iter().map(|&v| v as i64).collect();
                    assert_eq!(g, want[i].to_vec(), "{kernel:?} query {i}");
                }
                let g: Vec<i64> = got1[0].0.iter().map(|&v| v as i64).collect();
                assert_eq!(g, want[3].to_vec(), "{kernel:?} single query");
            }
            ran.push(level.name());
        }
        eprintln!(
            "ndt-index kernels: exact integer sums on levels {ran:?} ({})",
            ndt_cpu::describe()
        );
        assert_eq!(ran.len(), ndt_cpu::runnable().len());
    }
}
