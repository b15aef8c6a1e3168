//! Times the fused eval attention at a given size: `cargo run --release -p ndt-net --example
//! attention_timing -- [batch] [heads] [seq] [head_dim] [reps]`. Prints the best and median
//! ms per call and GFLOP/s (`4 * b * h * n^2 * d` flops per call).

/// mimalloc, tuned in `main`: tensor-sized blocks are reused without page faults.
#[global_allocator]
static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;

use std::time::Instant;

use candle_core::{Device, Tensor};
use ndt_net::attention::{AttentionDropout, attention};

fn main() -> candle_core::Result<()> {
    let arg = |i: usize, d: usize| -> usize {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (b, h, n, d, reps) = (arg(1, 1), arg(2, 4), arg(3, 2000), arg(4, 64), arg(5, 20));
    ndt_net::tune_allocator_for_tensors();
    let dev = Device::Cpu;
    let q = Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?;
    let k = Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?;
    let v = Tensor::randn(0f32, 1.0, (b, h, n, d), &dev)?;
    attention(&q, &k, &v, &AttentionDropout::NONE)?;
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        attention(&q, &k, &v, &AttentionDropout::NONE)?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let flops = (4 * b * h * n * n * d) as f64;
    let (best, med) = (times[0], times[times.len() / 2]);
    println!(
        "attention {b}x{h}x{n}x{d}: best {:.2} ms ({:.1} GFLOP/s), median {:.2} ms ({:.1} GFLOP/s)",
        best * 1e3,
        flops / best / 1e9,
        med * 1e3,
        flops / med / 1e9
    );
    Ok(())
}
