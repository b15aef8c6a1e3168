//! The NDT-Transformer network at realistic sizes: paper-size eval forward (1 cloud, batch 8),
//! `small`-preset forward and forward+backward for a 44-cloud training batch, beside the matmul
//! throughput of this machine measured in the same run (candle's matmul, i.e. the `gemm`
//! crate, and the packed AVX-512 kernels the eval forward uses).
//!
//! `cargo bench -p ndt-benches --bench net`. Throughput is reported as elements = flops
//! ([`NetConfig::forward_flops`] per cloud; forward+backward counted as 3x forward), so
//! criterion's "Gelem/s" reads as GFLOP/s; ms per cloud = time / batch.

/// mimalloc, tuned in `main`: tensor-sized blocks are reused without page faults.
#[global_allocator]
static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;

use std::hint::black_box;
use std::time::Duration;

use candle_core::{Device, Tensor};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndt_net::{AttentionImpl, ForwardMode, NdtTransformer, NetConfig};

/// Deterministic cells `[batch, n_cells, 12]`: means in [-1, 1], unscaled covariances ~1e-3.
fn cells(batch: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut next = || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
    };
    (0..batch * n * 12)
        .map(|i| if i % 12 < 3 { next() } else { 1e-3 * next() })
        .collect()
}

fn bench_matmul(c: &mut Criterion) {
    let mut group = c.benchmark_group("matmul");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let dev = Device::Cpu;
    // The shapes of the feed-forward / conv2 matmuls at paper size.
    for (m, k, n) in [(2000, 256, 1024), (2000, 512, 1024), (16000, 256, 1024)] {
        let a = Tensor::randn(0f32, 1.0, (m, k), &dev).expect("a");
        let w = Tensor::randn(0f32, 1.0, (n, k), &dev).expect("w");
        group.throughput(Throughput::Elements((2 * m * k * n) as u64));
        group.bench_with_input(
            BenchmarkId::new("x_wT", format!("{m}x{k}x{n}")),
            &(),
            |b, _| b.iter(|| black_box(&a).matmul(&w.t().expect("t")).expect("matmul")),
        );
        // The packed kernels of the eval forward (weight packed once, as a layer is), at the
        // process's level (`NDT_ISA` lowers it).
        let xs = a.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("x");
        let ws = w.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("w");
        let lin = ndt_net::PackedLinear::new(&ws, n, k, None, false).expect("packed");
        group.bench_with_input(
            BenchmarkId::new(
                format!("packed_{}_x_wT", lin.level()),
                format!("{m}x{k}x{n}"),
            ),
            &(),
            |b, _| b.iter(|| lin.forward(black_box(&xs), m).expect("packed matmul")),
        );
    }
    group.finish();
}

fn bench_forward(c: &mut Criterion) {
    ndt_net::tune_allocator_for_tensors();
    let mut group = c.benchmark_group("net_forward");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(10));
    let dev = Device::Cpu;
    let cases = [
        ("paper", NetConfig::paper(), 1, AttentionImpl::Fused),
        ("paper", NetConfig::paper(), 1, AttentionImpl::Reference),
        ("paper", NetConfig::paper(), 8, AttentionImpl::Fused),
        ("small", NetConfig::small(), 44, AttentionImpl::Fused),
    ];
    eprintln!("net_forward: {}", ndt_cpu::describe());
    for (name, cfg, batch, kernel) in cases {
        let mut net = NdtTransformer::new(cfg.clone(), &dev).expect("net");
        net.set_attention_impl(kernel);
        // Fused: the frozen inference model (packed once); Reference: the candle composition.
        let frozen = ndt_net::FrozenNet::new(&net).expect("frozen");
        let x = ndt_net::CellBatch::from_rows(cells(batch, cfg.n_cells, 1), cfg.n_cells)
            .expect("cells");
        group.throughput(Throughput::Elements(
            (cfg.forward_flops() * batch as f64) as u64,
        ));
        let id = BenchmarkId::new(format!("{name}_{kernel:?}").to_lowercase(), batch);
        group.bench_with_input(id, &(), |b, _| {
            b.iter(|| match kernel {
                AttentionImpl::Fused => frozen.describe(black_box(&x)).expect("forward"),
                _ => net.describe(black_box(&x)).expect("forward"),
            })
        });
    }
    group.finish();
}

fn bench_train(c: &mut Criterion) {
    ndt_net::tune_allocator_for_tensors();
    let mut group = c.benchmark_group("net_forward_backward");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(20));
    let dev = Device::Cpu;
    let cfg = NetConfig::small();
    let batch = 44;
    let net = NdtTransformer::new(cfg.clone(), &dev).expect("net");
    let x = Tensor::from_vec(cells(batch, cfg.n_cells, 2), (batch, cfg.n_cells, 12), &dev)
        .expect("cells");
    group.throughput(Throughput::Elements(
        (3.0 * cfg.forward_flops() * batch as f64) as u64,
    ));
    group.bench_with_input(BenchmarkId::new("small_fused", batch), &(), |b, _| {
        b.iter(|| {
            let out = net
                .forward_detailed(black_box(&x), ForwardMode::Train { dropout: 0.1 })
                .expect("forward");
            let loss = out.descriptor.sqr().expect("sqr").sum_all().expect("sum");
            loss.backward().expect("backward")
        })
    });
    group.finish();
}

// Criterion's plot backend panics on machines without system fonts; the numbers are what
// matter here, so plots are off (the HTML report still lists every estimate).
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench_matmul, bench_forward, bench_train
}
criterion_main!(benches);
