//! Measures this machine's f32 FMA peak, the yardstick of the packed kernels' efficiency:
//! `cargo run --release -p ndt-net --example fma_peak -- [threads]`. Each thread runs 12
//! independent chains of 16-lane multiply-adds held in registers (12 x 2 ymm on AVX2, 12 zmm on
//! AVX-512: enough chains to cover the FMA latency on two pipes), compiled for the process's
//! level (`NDT_ISA` lowers it), and the best of 5 runs is printed in GFLOP/s (2 flops per lane).

use std::time::Instant;

type V16 = [f32; 16];
const CHAINS: usize = 12;
const ITERS: usize = 20_000_000;

#[inline(always)]
fn chains() -> f32 {
    let mut acc = [[0.0f32; 16]; CHAINS];
    for (i, a) in acc.iter_mut().enumerate() {
        a.fill(i as f32 * 1e-3);
    }
    let (x, y): (V16, V16) = std::hint::black_box(([0.999_999; 16], [1e-7; 16]));
    for _ in 0..ITERS {
        for a in acc.iter_mut() {
            for ((o, &xv), &yv) in a.iter_mut().zip(&x).zip(&y) {
                *o = o.mul_add(xv, yv);
            }
        }
    }
    acc.iter().flatten().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,fma")]
unsafe fn chains_avx512() -> f32 {
    chains()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2() -> f32 {
    chains()
}

fn run() -> f32 {
    match ndt_cpu::isa() {
        // SAFETY: the level was detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        ndt_cpu::Isa::Avx512 => unsafe { chains_avx512() },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        ndt_cpu::Isa::Avx2 => unsafe { chains_avx2() },
        _ => chains(),
    }
}

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        let sums: Vec<f32> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads).map(|_| s.spawn(run)).collect();
            hs.into_iter().map(|h| h.join().expect("thread")).collect()
        });
        std::hint::black_box(sums);
        best = best.min(t.elapsed().as_secs_f64());
    }
    let flops = (threads * ITERS * CHAINS * 16 * 2) as f64;
    println!(
        "{}: {threads} threads, f32 FMA peak {:.1} GFLOP/s (best of 5)",
        ndt_cpu::describe(),
        flops / best / 1e9
    );
}
