//! Fused CPU attention vs the plain candle reference at the NDT-Transformer's sizes.
//!
//! `cargo bench -p ndt-benches --bench attention`. Throughput is reported as elements = flops
//! (`4 * b * h * n^2 * d` forward: two `n x n x d` matmuls; forward+backward counted as
//! `3x` forward: the 6 matmuls of the mathematics, not the fused backward's recomputation of
//! the scores), so criterion's "Gelem/s" reads as GFLOP/s.

use std::hint::black_box;
use std::time::Duration;

use candle_core::{Device, Result, Tensor, Var};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndt_net::attention::{AttentionDropout, attention, reference_attention};

type AttnFn = fn(&Tensor, &Tensor, &Tensor, &AttentionDropout) -> Result<Tensor>;

fn qkv(b: usize, h: usize, n: usize, d: usize) -> Result<(Tensor, Tensor, Tensor)> {
    let dev = Device::Cpu;
    Ok((
        Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?,
        Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?,
        Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?,
    ))
}

fn forward_flops(b: usize, h: usize, n: usize, d: usize) -> u64 {
    (4 * b * h * n * n * d) as u64
}

fn bench_forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("attention_forward");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    let eval = AttentionDropout::NONE;
    for (b, h, n, d) in [(1, 4, 2000, 64), (8, 4, 2000, 64)] {
        let (q, k, v) = qkv(b, h, n, d).expect("inputs");
        group.throughput(Throughput::Elements(forward_flops(b, h, n, d)));
        let shape = format!("{b}x{h}x{n}x{d}");
        for (name, f) in [
            ("fused", attention as AttnFn),
            ("reference", reference_attention as AttnFn),
        ] {
            group.bench_with_input(BenchmarkId::new(name, &shape), &(), |bench, _| {
                bench.iter(|| f(black_box(&q), &k, &v, &eval).expect("attention"))
            });
        }
    }
    group.finish();
}

fn bench_train(c: &mut Criterion) {
    let mut group = c.benchmark_group("attention_forward_backward");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8));
    let dropout = AttentionDropout { p: 0.1, seed: 1 };
    // The `small` preset's training batch (44 clouds, 1000 cells, 2 heads of 32) and a
    // paper-size cloud (4 heads of 64, 2000 cells).
    for (b, h, n, d) in [(44, 2, 1000, 32), (1, 4, 2000, 64)] {
        let (q, k, v) = qkv(b, h, n, d).expect("inputs");
        let w = Tensor::randn(0f32, 1.0, (b, h, n, d), &Device::Cpu).expect("weights");
        group.throughput(Throughput::Elements(forward_flops(b, h, n, d) * 3));
        let shape = format!("{b}x{h}x{n}x{d}");
        for (name, f) in [
            ("fused", attention as AttnFn),
            ("reference", reference_attention as AttnFn),
        ] {
            group.bench_with_input(BenchmarkId::new(name, &shape), &(), |bench, _| {
                bench.iter(|| {
                    let (qv, kv, vv) = (
                        Var::from_tensor(&q).expect("var"),
                        Var::from_tensor(&k).expect("var"),
                        Var::from_tensor(&v).expect("var"),
                    );
                    let out =
                        f(qv.as_tensor(), kv.as_tensor(), vv.as_tensor(), &dropout).expect("fwd");
                    let loss = (out * &w).and_then(|x| x.sum_all()).expect("loss");
                    loss.backward().expect("backward")
                })
            });
        }
    }
    group.finish();
}

// Criterion's plot backend panics on machines without system fonts; the numbers are what
// matter here, so plots are off (the HTML report still lists every estimate).
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench_forward, bench_train
}
criterion_main!(benches);
