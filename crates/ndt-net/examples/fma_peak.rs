//! Measures this machine's f32 FMA peak, the yardstick of the packed kernels' efficiency:
//! `cargo run --release -p ndt-net --example fma_peak -- [threads]`. Each thread runs 10
//! independent chains of vector multiply-adds in registers (`std::arch` intrinsics: ymm on
//! AVX2, zmm on AVX-512: enough chains to cover the FMA latency on two pipes) at the process's
//! level (`NDT_ISA` lowers it; the portable level has no peak to measure), and the best of 5
//! runs is printed in GFLOP/s (2 flops per lane).

use std::time::Instant;

const ITERS: usize = 50_000_000;
const CHAINS: usize = 10;

/// Runs the chains; returns (a value that depends on them, flops done).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2() -> (f32, f64) {
    use std::arch::x86_64::*;
    let x = _mm256_set1_ps(0.999_999);
    let y = _mm256_set1_ps(1e-7);
    let mut acc = [_mm256_setzero_ps(); CHAINS];
    for _ in 0..ITERS {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, x, y);
        }
    }
    let mut s = _mm256_setzero_ps();
    for a in acc {
        s = _mm256_add_ps(s, a);
    }
    let mut out = [0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    (out.iter().sum(), (ITERS * CHAINS * 8 * 2) as f64)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn chains_avx512() -> (f32, f64) {
    use std::arch::x86_64::*;
    let x = _mm512_set1_ps(0.999_999);
    let y = _mm512_set1_ps(1e-7);
    let mut acc = [_mm512_setzero_ps(); CHAINS];
    for _ in 0..ITERS {
        for a in acc.iter_mut() {
            *a = _mm512_fmadd_ps(*a, x, y);
        }
    }
    let mut s = _mm512_setzero_ps();
    for a in acc {
        s = _mm512_add_ps(s, a);
    }
    (_mm512_reduce_add_ps(s), (ITERS * CHAINS * 16 * 2) as f64)
}

fn run() -> (f32, f64) {
    match ndt_cpu::isa() {
        // SAFETY: the level was detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        ndt_cpu::Isa::Avx512 => unsafe { chains_avx512() },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        ndt_cpu::Isa::Avx2 => unsafe { chains_avx2() },
        _ => (0.0, 0.0),
    }
}

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut best = f64::INFINITY;
    let mut flops = 0.0;
    for _ in 0..5 {
        let t = Instant::now();
        let runs: Vec<(f32, f64)> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads).map(|_| s.spawn(run)).collect();
            hs.into_iter().map(|h| h.join().expect("thread")).collect()
        });
        best = best.min(t.elapsed().as_secs_f64());
        flops = runs.iter().map(|r| r.1).sum();
        std::hint::black_box(runs);
    }
    println!(
        "{}: {threads} threads, f32 FMA peak {:.1} GFLOP/s (best of 5)",
        ndt_cpu::describe(),
        flops / best / 1e9
    );
}
