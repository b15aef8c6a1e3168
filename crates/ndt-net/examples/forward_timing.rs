//! Times eval forwards of a preset: `cargo run --release -p ndt-net --example forward_timing --
//! [paper|small] [batch] [reps] [train|composition]`. Prints the CPU and kernel level
//! (`NDT_ISA=avx2|portable` lowers it), ms per cloud and GFLOP/s (see
//! `NetConfig::forward_flops`; with `train`: forward + backward of sum(descriptor^2), 3x flops).
//! Eval runs a [`ndt_net::FrozenNet`] (weights packed once); `composition` times the candle
//! composition (`AttentionImpl::Reference`, the gemm crate) instead.

/// mimalloc, tuned in `main`: tensor-sized blocks are reused without page faults.
#[global_allocator]
static GLOBAL: ndt_net::TensorAllocator = ndt_net::TensorAllocator;

use std::time::Instant;

use ndt_net::{NdtTransformer, NetConfig};

fn main() -> Result<(), ndt_net::NetError> {
    let args: Vec<String> = std::env::args().collect();
    if std::env::var_os("NDT_DEFAULT_MALLOC").is_none() {
        ndt_net::tune_allocator_for_tensors();
    }
    let cfg = match args.get(1).map(String::as_str) {
        Some("small") => NetConfig::small(),
        _ => NetConfig::paper(),
    };
    let batch: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let reps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5);
    let mut net = NdtTransformer::new(cfg.clone(), &candle_core::Device::Cpu)?;
    let composition = args.get(4).is_some_and(|s| s == "composition");
    if composition {
        net.set_attention_impl(ndt_net::AttentionImpl::Reference);
    }
    let frozen = ndt_net::FrozenNet::new(&net)?;
    eprintln!(
        "{}; {}",
        ndt_cpu::describe(),
        if composition {
            "candle composition".to_string()
        } else {
            format!("packed kernels: {:?}", frozen.level())
        }
    );
    let cells: Vec<f32> = (0..batch * cfg.n_cells * 12)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0 - 1.0) * if i % 12 < 3 { 1.0 } else { 1e-3 })
        .collect();
    let train = args.get(4).is_some_and(|s| s == "train");
    let x = candle_core::Tensor::from_slice(
        &cells,
        (batch, cfg.n_cells, 12),
        &candle_core::Device::Cpu,
    )?;
    let batch_cells = ndt_net::CellBatch::from_rows(cells.clone(), cfg.n_cells)?;
    let step = || -> Result<(), ndt_net::NetError> {
        if train {
            let t0 = Instant::now();
            let d = net.forward_train(&x)?;
            let loss = d.sqr()?.sum_all()?;
            let t1 = Instant::now();
            loss.backward()?;
            if std::env::var_os("NDT_TIMING_SPLIT").is_some() {
                let (f, b) = (t1 - t0, t1.elapsed());
                eprintln!(
                    "forward {:.0} ms, backward {:.0} ms",
                    f.as_secs_f64() * 1e3,
                    b.as_secs_f64() * 1e3
                );
            }
        } else if composition {
            net.describe(&batch_cells)?;
        } else {
            frozen.describe(&batch_cells)?;
        }
        Ok(())
    };
    step()?;
    let mut times = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        step()?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let (best, t) = (times[0], times[times.len() / 2]);
    let flops = cfg.forward_flops() * batch as f64 * if train { 3.0 } else { 1.0 };
    println!(
        "batch {batch}: {:.1} ms/iter, {:.1} ms/cloud, {:.1} GFLOP/s (median of {reps}); \
         best {:.1} ms/cloud, {:.1} GFLOP/s",
        t * 1e3,
        t * 1e3 / batch as f64,
        flops / t / 1e9,
        best * 1e3 / batch as f64,
        flops / best / 1e9
    );
    Ok(())
}
